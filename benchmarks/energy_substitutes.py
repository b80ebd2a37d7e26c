"""Does an energy preference alone turn IQL away from a MetaWorld expert? Reward substitutes for one relabeled file.

The simulated crowd's MetaWorld criteria include energy (minus the summed squared action, `prefs.criteria`). Where
the scripted policy's actions are larger than random ones (window-close), annotators who prefer low energy rank the
expert's steps below random play. This script writes copies of a relabeled MetaWorld file (`prefmoe relabel`, or a
pipeline cell's `relabeled.hdf5`, which keeps the true reward in `infos/true_reward`) whose per-step rewards are
replaced, every series in standard units (z-scored over the file's steps), so that `prefmoe policy train` on each
tells what a reward's action dependence does to IQL:
- `true`: the true reward;
- `true_plus_noise`: true + c * iid Gaussian noise (`--dose` c): a term of the same size that no action carries;
- `true_plus_energy`: true + c * low energy (minus the squared action norm);
- `learned_minus_energy`: the file's learned reward minus its least-squares low-energy part (fitted with the true
  reward as the other regressor);
- `learned_minus_action`: the learned reward minus its least-squares part on action features (each dimension's a,
  a^2 and |a|, fitted with the true reward), which leaves the reward with no linear dependence on those features.
`--dose` defaults to the file's own ratio of the low-energy coefficient to the true reward's, so the energy term has
the learned reward's strength; another `--dose` into another `--out` gives a dose-response. It prints the fit and
the training commands.

    .venv/bin/python benchmarks/energy_substitutes.py \\
        docs/results/readout-cpu/cells/window-close--mr--s0--e3428e91f2/relabeled.hdf5 --out /tmp/substitutes
    .venv/bin/python benchmarks/energy_substitutes.py \
        docs/results/readout-cpu/cells/window-close--mr--s0--e3428e91f2/relabeled.hdf5 --out /tmp/dose010 --dose 0.1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.locate import load_dataset


def standard(x: np.ndarray) -> np.ndarray:
    """`x` in standard units over its entries (float64)."""
    x = np.asarray(x, np.float64)
    return (x - x.mean(axis=0)) / x.std(axis=0)


def action_features(actions: np.ndarray) -> np.ndarray:
    """(N, 3 A) standardized a, a^2 and |a| of each action dimension."""
    a = np.asarray(actions, np.float64)
    return standard(np.concatenate([a, a ** 2, np.abs(a)], axis=1))


def fitted_part(target: np.ndarray, true: np.ndarray, features: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Least squares of `target` on [true, features, 1]: (the features' fitted part, true's coefficient, the
    features' coefficients)."""
    design = np.concatenate([true[:, None], features, np.ones((len(true), 1))], axis=1)
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    return features @ coef[1:-1], float(coef[0]), coef[1:-1]


def substitutes(learned: np.ndarray, true: np.ndarray, actions: np.ndarray, dose: float | None,
                seed: int) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """The reward series of the module docstring and the fit behind them (`dose`, the energy and true coefficients,
    the action part's standard deviation)."""
    r, t = standard(learned), standard(true)
    low_energy = standard(-np.square(np.asarray(actions, np.float64)).sum(axis=1))
    energy_part, true_coef, energy_coef = fitted_part(r, t, low_energy[:, None])
    action_part, _, _ = fitted_part(r, t, action_features(actions))
    c = float(energy_coef[0] / true_coef) if dose is None else dose
    noise = standard(np.random.default_rng(seed).normal(size=len(t)))
    series = {"true": t, "true_plus_noise": t + c * noise, "true_plus_energy": t + c * low_energy,
              "learned_minus_energy": r - energy_part,
              "learned_minus_action": r - action_part}
    fit = {"dose": c, "true_coef": true_coef, "low_energy_coef": float(energy_coef[0]),
           "action_part_std": float(action_part.std())}
    return series, fit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", type=Path, help="a relabeled MetaWorld file with infos/true_reward")
    parser.add_argument("--out", type=Path, required=True, help="folder for the substitute files")
    parser.add_argument("--dose", type=float, default=None, help="c of the module docstring (default: the fit's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise series")
    args = parser.parse_args()
    data = load_dataset(args.file)
    if "true_reward" not in data.infos:
        raise SystemExit(f"{args.file}: no 'infos/true_reward' (relabel a dataset that has true rewards)")
    series, fit = substitutes(data.rewards, data.infos["true_reward"], data.actions, args.dose, args.seed)
    print(f"{args.file}: learned = {fit['true_coef']:+.3f} true {fit['low_energy_coef']:+.3f} low energy "
          f"(standard units); dose {fit['dose']:.3f}; action part std {fit['action_part_std']:.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    task = data.metadata.get("task", "TASK")
    for name, rewards in series.items():
        path = save_hdf5(data.with_rewards(rewards.astype(np.float32), {"substitute": name, **fit}),
                         args.out / f"{name}.hdf5")
        print(f"prefmoe policy train --dataset {path} --task {task} --out {args.out / name} --preset cpu --seed 0")


if __name__ == "__main__":
    main()
