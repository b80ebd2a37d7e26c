"""The readout comparison: one reward model per (task, model, seed) relabeled by each readout, then IQL.

Per (task, model, readout): the policy score (mean over seeds with a t interval), the relabeled rewards' fidelity
(Spearman with the true reward per step, per training-length segment and per episode return), and the paired
difference against the `last` readout over matched seeds (same reward model, same policy seed) with a 95%
percentile bootstrap interval. A Markovian model (MR) and the reference methods have no readout (`-`); they are the
reference rows.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from prefmoe.experiments.headroom import Estimate, estimate
from prefmoe.experiments.report_tables import markdown_section, number
from prefmoe.experiments.statistics import bootstrap_ci
from prefmoe.experiments.sweep_data import meaningless

if TYPE_CHECKING:
    from prefmoe.experiments.sweep_data import Row, SweepData

BASE_READOUT = "last"
NO_READOUT = "-"  # the readout column of a reference method or a Markovian model (MR): one reward per transition
FIDELITY_KEYS = ("spearman_step", "spearman_segment", "spearman_return")


@dataclass
class ReadoutRow:
    task: str
    model: str
    readout: str
    score: Estimate | None
    fidelity: dict[str, float | None] = field(default_factory=dict)
    """Mean over seeds of each FIDELITY_KEYS number."""
    diff: float | None = None
    """Mean of (this readout - last) over matched seeds."""
    diff_ci: tuple[float, float] | None = None
    matched: int = 0


def readout_rows(data: SweepData) -> list[ReadoutRow]:
    """Rows for a sweep whose cells vary `readout`; [] otherwise."""
    if "readout" not in data.varying:
        return []
    groups: dict[tuple[str, str, str], list[Row]] = defaultdict(list)
    for row in data.rows:
        if row.status == "done" and row.score is not None:
            readout = NO_READOUT if meaningless("readout", row.model) else row.config.get("readout") or BASE_READOUT
            groups[(row.task, row.model, readout)].append(row)
    task_order = {t: i for i, t in enumerate(data.tasks())}
    out = []
    for (task, model, readout), rows in sorted(groups.items(), key=lambda kv: (task_order[kv[0][0]], kv[0][1],
                                                                             kv[0][2] != BASE_READOUT, kv[0][2])):
        entry = ReadoutRow(task, model, readout, estimate(rows))
        for key in FIDELITY_KEYS:
            vals = [float(r.relabel[key]) for r in rows if r.relabel.get(key) is not None]
            entry.fidelity[key] = float(np.mean(vals)) if vals else None
        base = {r.seed: r.score for r in groups.get((task, model, BASE_READOUT), [])}
        if readout != BASE_READOUT and base:
            diffs = np.array([r.score - base[r.seed] for r in rows if r.seed in base], dtype=np.float64)
            if diffs.size:
                entry.diff, entry.matched = float(diffs.mean()), int(diffs.size)
                entry.diff_ci = bootstrap_ci(diffs) if diffs.size > 1 else None
        out.append(entry)
    return out


def readout_markdown(rows: list[ReadoutRow]) -> list[str]:
    body = []
    for r in rows:
        score = "-" if r.score is None else f"{r.score.mean:.1f} [{r.score.lo:.1f}, {r.score.hi:.1f}]"
        diff = "-" if r.diff is None else f"{r.diff:+.1f} ({r.matched})"
        ci = "-" if r.diff_ci is None else f"{r.diff_ci[0]:+.1f} to {r.diff_ci[1]:+.1f}"
        seeds = "-" if r.score is None else str(r.score.seeds)
        body.append([r.task, r.model, r.readout, seeds, score, *(number(r.fidelity[k], 2) for k in FIDELITY_KEYS),
                     diff, ci])
    return markdown_section(
        "Readouts",
        "Policy score per task, model and readout (mean over seeds, 95% interval), the relabeled rewards' "
        "Spearman correlation with the true reward (per step / per training-length segment / per episode "
        "return, mean over seeds) and the paired difference against `last` over matched seeds (the same "
        "reward model relabeled two ways; 95% percentile bootstrap).",
        ["task", "model", "readout", "seeds", "IQL score", "Spearman step", "segment", "return", "minus `last`",
         "95% CI"], body)
