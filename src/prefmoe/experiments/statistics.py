"""Statistics the reports share: mean and std over seeds, the bootstrap interval of a mean difference over matched
runs, and the paired comparisons of the proposed models (PrefMoE, the annotator-aware model) with each baseline."""

from __future__ import annotations

from typing import Any

import numpy as np

from prefmoe.experiments.pipeline import REFERENCE_METHODS
from prefmoe.experiments.sweep_data import PROPOSED, SweepData, meaningless


def bootstrap_ci(diffs: np.ndarray, n_resamples: int = 5000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean of `diffs` (resampling matched pairs)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, diffs.size, size=(n_resamples, diffs.size))
    means = diffs[idx].mean(axis=1)
    return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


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
    by_key: dict[tuple[str, tuple, str, int], float] = {}
    for row in data.rows:
        if row.score is not None:
            by_key[(row.column, row.context, row.task, row.seed)] = row.score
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
            pairs = [(task, seed, score, by_key[(b_col, b_ctx, task, seed)])
                     for (col, _ctx, task, seed), score in by_key.items()
                     if col == p_col and (b_col, b_ctx, task, seed) in by_key]
            if not pairs:
                continue
            diffs = np.array([p - b for _, _, p, b in pairs])
            lo, hi = bootstrap_ci(diffs) if diffs.size > 1 else (float("nan"), float("nan"))
            tasks = sorted({t for t, *_ in pairs})
            wins = sum(np.mean([p - b for t2, _, p, b in pairs if t2 == t]) > 0 for t in tasks)
            out.append({"model": p_col, "baseline": b_col, "n_pairs": int(diffs.size), "n_tasks": len(tasks),
                        "mean_diff": float(diffs.mean()), "ci95": [lo, hi], "tasks_won": int(wins)})
    return out


def _same_setting(model: str, context: tuple, other: str, other_context: tuple) -> bool:
    """Whether two columns' settings agree on every setting that means something for both models."""
    return all(value == other_value or meaningless(key, model) or meaningless(key, other)
               for (key, value), (_, other_value) in zip(context, other_context, strict=True))
