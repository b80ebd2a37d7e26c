"""Does an energy preference alone turn IQL away from a MetaWorld expert? Reward substitutes for one relabeled file.

The simulated crowd's MetaWorld criteria include energy (minus the summed squared action, `prefs.criteria`). Where
the scripted policy's actions are larger than random ones (window-close), annotators who prefer low energy rank the
expert's steps below random play. This script writes copies of a relabeled MetaWorld file (`prefmoe relabel`, or a
pipeline cell's `relabeled.hdf5`, which keeps the true reward in `infos/true_reward`) whose per-step rewards are
replaced, each term in standard units (z-scored over the file's steps; IQL's reward scaling takes care of the
sums' scale), so that `prefmoe policy train` on each tells what a reward's action dependence does to IQL:
- `true`: the true reward;
- `true_plus_noise`: true + c * iid Gaussian noise (`--dose` c): a term of the same size that no action carries;
- `true_plus_energy`: true + c * low energy (minus the squared action norm);
- `learned_minus_energy`: the file's learned reward minus its least-squares low-energy part (fitted with the true
  reward as the other regressor);
- `learned_minus_action`: the learned reward minus its least-squares part on action features (each dimension's a,
  a^2 and |a|, fitted with the true reward), which leaves no linear dependence on those features once the true
  reward is accounted for.
`--dose` defaults to the file's own ratio of the low-energy coefficient to the true reward's, so the energy term has
the learned reward's strength; another `--dose` into another `--out` gives a dose-response. It prints the fit and
the training commands.

    .venv/bin/python benchmarks/energy_substitutes.py \\
        docs/results/readout-cpu/cells/window-close--mr--s0--e3428e91f2/relabeled.hdf5 --out /tmp/substitutes
    .venv/bin/python benchmarks/energy_substitutes.py \\
        docs/results/readout-cpu/cells/window-close--mr--s0--e3428e91f2/relabeled.hdf5 --out /tmp/dose010 --dose 0.1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.locate import load_dataset
from prefmoe.prefs.criteria import energy_criterion

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the benchmarks folder, for a sibling script
from reward_criteria_weights import fit, zscore  # noqa: E402


def action_features(actions: np.ndarray) -> np.ndarray:
    """(N, F) standardized a, a^2 and |a| of each action dimension, constant columns left out."""
    a = np.asarray(actions, np.float64)
    features = np.concatenate([a, a ** 2, np.abs(a)], axis=1)
    return zscore(features[:, np.ptp(features, axis=0) > 0])


def substitutes(learned: np.ndarray, true: np.ndarray, actions: np.ndarray, dose: float | None,
                seed: int) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """The reward series of the module docstring and the fit behind them (`dose`, the true and low-energy
    coefficients, the action part's standard deviation)."""
    criterion = energy_criterion(actions)  # minus the squared action norm: high where the action is small
    for name, x in (("learned reward", learned), ("true reward", true), ("squared action norm", criterion)):
        if np.ptp(x) == 0:
            raise SystemExit(f"the {name} is constant; it has no standard units")
    r, t, low_energy = zscore(np.asarray(learned, np.float64)), zscore(np.asarray(true, np.float64)), zscore(criterion)
    (true_coef, energy_coef), _ = fit(r, np.c_[t, low_energy])  # standardized partial coefficients
    features = action_features(actions)
    action_coef, _ = fit(r, np.c_[t, features])
    action_part = features @ action_coef[1:]
    if dose is None and true_coef <= 0:
        raise SystemExit(f"the learned reward does not rise with the true reward (coefficient {true_coef:+.3f}), so "
                         "it has no energy share to copy; give --dose")
    c = float(energy_coef / true_coef) if dose is None else dose
    noise = zscore(np.random.default_rng(seed).normal(size=len(t)))
    series = {"true": t, "true_plus_noise": t + c * noise, "true_plus_energy": t + c * low_energy,
              "learned_minus_energy": r - energy_coef * low_energy, "learned_minus_action": r - action_part}
    fit_info = {"dose": c, "true_coef": float(true_coef), "low_energy_coef": float(energy_coef),
                "action_part_std": float(action_part.std())}
    return series, fit_info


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
