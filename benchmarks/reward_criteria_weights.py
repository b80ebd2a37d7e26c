"""Which of the simulated crowd's criteria does a learned reward encode? Least squares on training-length segments.

The simulated crowd (`prefs.crowd`) labels by weighted criteria (`prefs.criteria`: on locomotion task, energy,
posture, smoothness, forward progress, staying alive); a latent type weights some of them as much as the task. A
reward model that fits the crowd learns a mixture of them. This tiles every episode of the original dataset into
50-step segments (an episode's first segment left out: the start windows of `last` and `window` carry offsets of
their own, see `readout_start_offsets.py`), sums each relabeled file's rewards and the true reward over each
segment, z-scores the sums, and regresses them on the z-scored criteria given (`--criteria`). It prints the
standardized coefficients, R^2, and the ratio of each coefficient to the first criterion's. The criteria are
correlated (on halfcheetah forward progress and energy -0.88 over these segments), so read the coefficients
together, against the true reward's row.

    .venv/bin/python benchmarks/reward_criteria_weights.py --dataset ../shared/data/halfcheetah-medium-replay.hdf5 \\
        docs/results/readout-cpu/cells/halfcheetah-medium-replay--*/relabeled.hdf5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from prefmoe.data.locate import load_dataset
from prefmoe.prefs.criteria import dataset_domain, segment_criteria


def zscore(x: np.ndarray) -> np.ndarray:
    return (x - x.mean(axis=0)) / x.std(axis=0)


def fit(y: np.ndarray, features: np.ndarray) -> tuple[np.ndarray, float]:
    """(standardized coefficients, R^2) of z-scored `y` on z-scored `features` with an intercept."""
    design = np.c_[zscore(features), np.ones(len(features))]
    target = zscore(y)
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    residual = target - design @ coef
    return coef[:-1], float(1.0 - residual.var() / target.var())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path, help="relabeled HDF5 files of the dataset")
    parser.add_argument("--dataset", required=True, type=Path, help="the original dataset (its rewards are the task)")
    parser.add_argument("--criteria", nargs="+", default=["forward", "energy", "posture", "smoothness"])
    parser.add_argument("--horizon", type=int, default=50, help="segment length (the cpu preset's: 50)")
    args = parser.parse_args()
    base = load_dataset(args.dataset)
    h = args.horizon
    starts = np.array([s + k * h for s, n in zip(base.episode_starts, base.episode_lengths, strict=True)
                       for k in range(1, n // h)], dtype=np.int64)
    criteria = segment_criteria(base, starts, h, dataset_domain(base))
    unknown = [c for c in args.criteria if c not in criteria.names]
    if unknown:
        parser.error(f"unknown criteria {unknown}; the dataset's are {list(criteria.names)}")
    features = criteria.totals[:, [criteria.names.index(c) for c in args.criteria]]
    window = starts[:, None] + np.arange(h)
    rows = [("true reward", "-", base.rewards.astype(np.float64))]
    fingerprint = base.fingerprint()
    for path in args.files:
        data = load_dataset(path)
        if data.metadata.get("relabel", {}).get("dataset_fingerprint") != fingerprint:
            parser.error(f"{path}: not a relabel of {args.dataset} (its dataset fingerprint differs)")
        rows.append((path.parent.name, data.metadata.get("relabel", {}).get("readout", "?"),
                     data.rewards.astype(np.float64)))
    print(f"{len(starts)} segments of {h} steps; corr({args.criteria[0]}, {args.criteria[1]}) = "
          f"{np.corrcoef(features[:, 0], features[:, 1])[0, 1]:+.2f}")
    print("| rewards | readout | " + " | ".join(args.criteria) + f" | R^2 | {args.criteria[1]} / {args.criteria[0]} |")
    print("|---" * (len(args.criteria) + 4) + "|")
    for name, readout, rewards in rows:
        coef, r2 = fit(rewards[window].sum(axis=1), features)
        print(f"| {name} | {readout} | " + " | ".join(f"{c:+.2f}" for c in coef)
              + f" | {r2:.2f} | {coef[1] / coef[0]:+.2f} |")


if __name__ == "__main__":
    main()
