"""Which of the simulated crowd's criteria does a learned reward encode? Least squares on training-length segments.

The simulated crowd (`prefs.crowd`) labels by weighted criteria (`prefs.criteria`: on locomotion task, energy,
posture, smoothness, forward progress, staying alive); a latent type weights some of them as much as the task. A
reward model that fits the crowd learns a mixture of them. This tiles every episode of the original dataset into
50-step segments (an episode's first segment left out: the start windows of `last` and `window` carry offsets of
their own, see `readout_start_offsets.py`), sums each relabeled file's rewards and the true reward over each
segment, z-scores the sums, and regresses them on the z-scored criteria (`--criteria`, default DEFAULT_CRITERIA of
the dataset's domain). It prints the standardized coefficients, R^2, and the second criterion's coefficient over
the first's. The criteria are correlated (on halfcheetah forward progress and energy -0.88 over these segments), so
read the coefficients together, against the true reward's row.

`--experts RUN` reads a mixture-of-experts reward model's run folder (PrefMoE and its variants; its checkpoint must
be there) instead: it scores the same segments as whole windows, the quantity the preferences trained, and prints
the mixture's row, each expert's row and each gate's mean and spread over the segments (a gate that barely moves
mixes the experts with fixed weights, whatever they encode).

    .venv/bin/python benchmarks/reward_criteria_weights.py --dataset ../shared/data/halfcheetah-medium-replay.hdf5 \\
        docs/results/readout-cpu/cells/halfcheetah-medium-replay--*/relabeled.hdf5
    .venv/bin/python benchmarks/reward_criteria_weights.py --dataset ../shared/data/halfcheetah-medium-replay.hdf5 \\
        --experts docs/results/readout-cpu/rewards/halfcheetah-medium-replay--prefmoe--s0--*/reward
    .venv/bin/python benchmarks/reward_criteria_weights.py --dataset ~/.cache/prefmoe/datasets/window-close--*.hdf5 \\
        docs/results/readout-cpu/cells/window-close--*/relabeled.hdf5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.locate import load_dataset
from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD
from prefmoe.prefs.criteria import dataset_domain, segment_criteria
from prefmoe.training.metrics import spearman
from prefmoe.training.run import load_reward_model

DEFAULT_CRITERIA: dict[str, tuple[str, ...]] = {
    # locomotion: forward progress stands for the task (the task reward is forward progress plus alive minus control)
    LOCOMOTION: ("forward", "energy", "posture", "smoothness"),
    # MetaWorld: success is left out, its segment sums correlate +0.96 with the task reward's on window-close
    METAWORLD: ("task", "energy", "time_to_success", "smoothness"),
    ANTMAZE: ("task", "energy", "goal_progress", "path_efficiency", "smoothness"),
}
"""Per domain, the criteria regressed on where `--criteria` is not given, the first the ratio column's denominator."""


def zscore(x: np.ndarray) -> np.ndarray:
    return (x - x.mean(axis=0)) / x.std(axis=0)


def fit(y: np.ndarray, features: np.ndarray) -> tuple[np.ndarray, float]:
    """(standardized coefficients, R^2) of z-scored `y` on z-scored `features` with an intercept."""
    design = np.c_[zscore(features), np.ones(len(features))]
    target = zscore(y)
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    residual = target - design @ coef
    return coef[:-1], float(1.0 - residual.var() / target.var())


def expert_rows(run: Path, base: OfflineDataset, starts: np.ndarray, horizon: int
                ) -> list[tuple[str, str, np.ndarray]]:
    """(name, gate mean +- spread, segment scores) of a mixture model's mixture and of each expert."""
    net, _ = load_reward_model(run, dataset=base)
    gates, experts, scores = [], [], []
    with torch.no_grad():
        for lo in range(0, len(starts), 256):
            seg = base.segments(starts[lo : lo + 256], horizon)
            out = net(torch.from_numpy(seg["observations"]), torch.from_numpy(seg["actions"]),
                      torch.from_numpy(seg["timesteps"]), torch.ones(seg["timesteps"].shape, dtype=torch.bool))
            if out.gates is None or out.expert_scores is None:
                raise SystemExit(f"{run}: {type(net).__name__} is not a mixture of experts (no gates)")
            gates.append(out.gates.numpy())
            experts.append(out.expert_scores.T.numpy())
            scores.append(out.score.numpy())
    g, rho = np.concatenate(gates), np.concatenate(experts)
    rows = [(f"{run.parent.name} mixture", "gates", np.concatenate(scores).astype(np.float64))]
    rows += [(f"expert {k}", f"gate {g[:, k].mean():.3f} +- {g[:, k].std():.3f}", rho[:, k].astype(np.float64))
             for k in range(g.shape[1])]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, help="relabeled HDF5 files of the dataset")
    parser.add_argument("--experts", action="append", default=[], type=Path, metavar="RUN",
                        help="a mixture model's reward run folder: its mixture's and each expert's segment scores")
    parser.add_argument("--dataset", required=True, type=Path, help="the original dataset (its rewards are the task)")
    parser.add_argument("--criteria", nargs="+", default=None, help="the criteria to regress on, the first the "
                        "ratio column's denominator (default: DEFAULT_CRITERIA of the dataset's domain); it takes "
                        "every word after it, so give the files before it")
    parser.add_argument("--horizon", type=int, default=50, help="segment length (the cpu preset's: 50)")
    args = parser.parse_args()
    if not args.files and not args.experts:
        parser.error("give relabeled files (before --criteria, which takes every word after it), --experts RUN, "
                     "or both")
    base = load_dataset(args.dataset)
    h = args.horizon
    starts = np.array([s + k * h for s, n in zip(base.episode_starts, base.episode_lengths, strict=True)
                       for k in range(1, n // h)], dtype=np.int64)
    domain = dataset_domain(base)
    criteria = segment_criteria(base, starts, h, domain)
    args.criteria = args.criteria or list(DEFAULT_CRITERIA[domain])
    unknown = [c for c in args.criteria if c not in criteria.names]
    if unknown:
        parser.error(f"unknown criteria {unknown}; the dataset's are {list(criteria.names)}")
    features = criteria.totals[:, [criteria.names.index(c) for c in args.criteria]]
    window = starts[:, None] + np.arange(h)
    rows = [("true reward", "-", base.rewards[window].sum(axis=1, dtype=np.float64))]
    fingerprint = base.fingerprint()
    for path in args.files:
        data = load_dataset(path)
        if data.metadata.get("relabel", {}).get("dataset_fingerprint") != fingerprint:
            parser.error(f"{path}: not a relabel of {args.dataset} (its dataset fingerprint differs)")
        rows.append((path.parent.name, data.metadata.get("relabel", {}).get("readout", "?"),
                     data.rewards[window].sum(axis=1, dtype=np.float64)))
    torch.set_num_threads(1)
    for run in args.experts:
        rows += expert_rows(run, base, starts, h)
    ratio = len(args.criteria) >= 2  # the ratio column (and the correlation line) need a second criterion
    summary = f"{len(starts)} segments of {h} steps"
    if ratio:
        summary += (f"; corr({args.criteria[0]}, {args.criteria[1]}) = "
                    f"{np.corrcoef(features[:, 0], features[:, 1])[0, 1]:+.2f}")
    print(summary)
    ratio_head = f" {args.criteria[1]} / {args.criteria[0]} |" if ratio else ""
    print("| segment sums of | readout (or gate) | " + " | ".join(args.criteria)
          + f" | R^2 |{ratio_head} Spearman with the true reward |")
    print("|---" * (len(args.criteria) + 4 + ratio) + "|")
    for name, readout, sums in rows:
        coef, r2 = fit(sums, features)
        ratio_cell = f" {coef[1] / coef[0]:+.2f} |" if ratio else ""
        print(f"| {name} | {readout} | " + " | ".join(f"{c:+.2f}" for c in coef)
              + f" | {r2:.2f} |{ratio_cell} {spearman(sums, rows[0][2]):+.2f} |")


if __name__ == "__main__":
    main()
