"""Statistics the reports share: mean and std over seeds, the bootstrap interval of a mean difference over matched
runs, the task-stratified bootstrap of a statistic of domain averages, and the paired comparisons of the proposed
models (`sweep_data.PROPOSED`: PrefMoE, the routed likelihood mixture, the annotator-aware model) with each
baseline."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from prefmoe.experiments.pipeline import REFERENCE_METHODS
from prefmoe.experiments.sweep_data import PROPOSED, SHORT_NAMES, SweepData, meaningless


def bootstrap_ci(diffs: np.ndarray, n_resamples: int = 5000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean of `diffs` (resampling matched pairs)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, diffs.size, size=(n_resamples, diffs.size))
    means = diffs[idx].mean(axis=1)
    return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


MIN_PAIRS_FOR_CI = 5
"""Below this many matched runs a report calls a bootstrap interval uninformative."""


def stratified_bootstrap(groups: Sequence[np.ndarray], statistic: Callable[[np.ndarray], np.ndarray],
                         n_resamples: int = 5000, seed: int = 0) -> tuple[float, tuple[float, float] | None]:
    """A statistic of domain averages and its 95% percentile interval, the tasks held fixed and their seeds
    resampled. `groups` holds one array per task, shape (runs, m): a row per matched run (seed), a column per
    quantity (a method, or a method at one setting). The domain average of each quantity is the mean over tasks of
    the task's mean over its runs; `statistic` maps such averages, shape (..., m), to the claim's number (a
    difference, a ratio), shape (...), NaN where it is undefined (a ratio over a score <= 0). The interval
    resamples each task's runs with replacement, independently per task. It is None when a task has fewer than two
    runs (that task's seeds could move the average, but one run cannot show how far) or when any resample's
    statistic is undefined. With 2-5 runs a task the percentile interval is narrower than a 95% one should be."""
    if not groups:
        raise ValueError("stratified_bootstrap needs at least one group")
    with np.errstate(divide="ignore", invalid="ignore"):
        point = float(statistic(np.mean([g.mean(axis=0) for g in groups], axis=0)))
    if any(len(g) < 2 for g in groups) or not np.isfinite(point):
        return point, None
    rng = np.random.default_rng(seed)
    means = np.zeros((n_resamples, groups[0].shape[1]))
    for g in groups:
        idx = rng.integers(0, len(g), size=(n_resamples, len(g)))
        means += g[idx].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        stats = statistic(means / len(groups))
    if not np.isfinite(stats).all():
        return point, None
    return point, (float(np.quantile(stats, 0.025)), float(np.quantile(stats, 0.975)))


@dataclass(frozen=True)
class Paired:
    """The differences a - b over matched runs: the keys both sides have, in sorted order, and their differences."""

    keys: tuple[Hashable, ...]
    diffs: np.ndarray

    @property
    def n(self) -> int:
        return int(self.diffs.size)

    @property
    def mean(self) -> float:
        """The mean difference; NaN without a matched run."""
        return float(self.diffs.mean()) if self.n else float("nan")

    @property
    def ci(self) -> tuple[float, float] | None:
        """The mean's 95% bootstrap interval; None under two matched runs."""
        return bootstrap_ci(self.diffs) if self.n > 1 else None


def paired(a: Mapping[Hashable, float], b: Mapping[Hashable, float]) -> Paired:
    """a - b over the keys both have (a seed, or a (task, seed)): how every report pairs runs. Sorted keys put
    seed 10 after seed 2 (the rows' file-name order put it before: an interval of a sweep with seeds of two digits
    can differ from one computed before 2026-12-18 in the resampling, not in the differences)."""
    keys = tuple(sorted(a.keys() & b.keys()))
    return Paired(keys, np.array([a[k] - b[k] for k in keys], dtype=np.float64))


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample std (ddof 1; 0 for one value)."""
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def paired_comparisons(data: SweepData) -> list[dict[str, Any]]:
    """Each proposed model's columns (`PROPOSED`, in order) minus each baseline column with the same other settings,
    over matched (task, seed). The baselines of a proposed model are the other non-reference models, less itself and
    the proposed models after it (PrefMoE's exclude the annotator-aware model, whose own include PrefMoE). A setting
    that means nothing for one of the two models need not match (`meaningless`): MR's cells are the same cells
    whatever readout a sequence model is read with, so every readout of PrefMoE is paired with them."""
    scores: dict[tuple[str, tuple], dict[tuple[str, int], float]] = defaultdict(dict)
    for row in data.rows:
        if row.score is not None:
            scores[(row.column, row.context)][(row.task, row.seed)] = row.score
    contexts = {r.column: (r.model, r.context) for r in data.rows}
    columns = {c: contexts[c] for c in data.columns()}
    out = []
    for p_col, (p_model, p_ctx) in columns.items():
        if p_model not in PROPOSED:
            continue
        not_baselines = (*PROPOSED[PROPOSED.index(p_model):], *REFERENCE_METHODS)
        for b_col, (b_model, b_ctx) in columns.items():
            if b_model in not_baselines or not _same_setting(p_model, p_ctx, b_model, b_ctx):
                continue
            diff = paired(scores[(p_col, p_ctx)], scores[(b_col, b_ctx)])
            if not diff.n:
                continue
            lo, hi = diff.ci or (float("nan"), float("nan"))
            by_task = defaultdict(list)
            for (task, _seed), d in zip(diff.keys, diff.diffs, strict=True):
                by_task[task].append(d)
            wins = sum(np.mean(ds) > 0 for ds in by_task.values())
            out.append({"model": p_col, "baseline": b_col, "n_pairs": diff.n, "n_tasks": len(by_task),
                        "mean_diff": diff.mean, "ci95": [lo, hi], "tasks_won": int(wins)})
    return out


def _same_setting(model: str, context: tuple, other: str, other_context: tuple) -> bool:
    """Whether two columns' settings agree on every setting that means something for both models."""
    return all(value == other_value or meaningless(key, model) or meaningless(key, other)
               for (key, value), (_, other_value) in zip(context, other_context, strict=True))


Trend = dict[tuple[str, str], dict[float, dict[int, float]]]
"""(domain, column family) -> setting value -> seed -> that seed's mean score over the domain's tasks it has."""


def column_family(column: str, name: str) -> str:
    """The column without its word for setting `name` (`prefmoe K=2 readout=window` -> `prefmoe readout=window`):
    the series an ablation of `name` draws one line for."""
    word = f"{SHORT_NAMES.get(name, name)}="
    return " ".join(w for w in column.split(" ") if not w.startswith(word))


def trend(data: SweepData, name: str) -> Trend:
    """The ablation trend of setting `name` that the report both plots and states: per domain (their metrics differ:
    success %, normalized score) and column family (the column without its `name` word: `prefmoe`, `mr`), each
    seed's mean over its tasks at each value of `name`."""
    scores: dict[tuple[str, str], dict[float, dict[int, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list)))
    for row in data.rows:
        x = row.config.get(name)
        if row.score is not None and x is not None:
            scores[(row.domain, column_family(row.column, name))][float(x)][row.seed].append(row.score)
    return {key: {x: {seed: float(np.mean(v)) for seed, v in seeds.items()} for x, seeds in by_x.items()}
            for key, by_x in scores.items()}
