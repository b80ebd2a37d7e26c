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
from typing import TYPE_CHECKING, Any

import numpy as np

from prefmoe.experiments.headroom import Estimate, estimate
from prefmoe.experiments.report_tables import markdown_section, number
from prefmoe.experiments.statistics import paired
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


def _groups(data: SweepData) -> dict[tuple[str, str, str], list[Row]]:
    """The finished runs by (task, model, readout); a model without a readout under NO_READOUT."""
    groups: dict[tuple[str, str, str], list[Row]] = defaultdict(list)
    for row in data.rows:
        if row.status == "done" and row.score is not None:
            readout = NO_READOUT if meaningless("readout", row.model) else row.config.get("readout") or BASE_READOUT
            groups[(row.task, model_label(row), readout)].append(row)
    return groups


def model_label(row: Row) -> str:
    """The row's model, with the relabeling reward where the cell names one other than the model's default
    (`prefmoe-annotator (majority)`): cells of one reward model relabeled by two of its rewards are two models
    here, never one whose seeds mix the two."""
    reward = row.config.get("relabel_reward")
    return row.model if reward is None or meaningless("relabel_reward", row.model) else f"{row.model} ({reward})"


def _seed_scores(rows: list[Row]) -> dict[int, float]:
    return {r.seed: float(r.score) for r in rows if r.score is not None}


def readout_rows(data: SweepData) -> list[ReadoutRow]:
    """Rows for a sweep whose cells vary `readout`; [] otherwise."""
    if "readout" not in data.varying:
        return []
    groups = _groups(data)
    task_order = {t: i for i, t in enumerate(data.tasks())}
    out = []
    for (task, model, readout), rows in sorted(groups.items(), key=lambda kv: (task_order[kv[0][0]], kv[0][1],
                                                                             kv[0][2] != BASE_READOUT, kv[0][2])):
        entry = ReadoutRow(task, model, readout, estimate(rows))
        for key in FIDELITY_KEYS:
            vals = [float(r.relabel[key]) for r in rows if r.relabel.get(key) is not None]
            entry.fidelity[key] = float(np.mean(vals)) if vals else None
        if readout != BASE_READOUT:
            diff = paired(_seed_scores(rows), _seed_scores(groups.get((task, model, BASE_READOUT), [])))
            if diff.n:
                entry.diff, entry.matched, entry.diff_ci = diff.mean, diff.n, diff.ci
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
        "Policy score per task, model and readout (mean over seeds, 95% t interval over them, cut to 0-100 for a "
        "success rate; one seed: its evaluation's interval), the relabeled rewards' "
        "Spearman correlation with the true reward (per step / per training-length segment / per episode "
        "return, mean over seeds) and the paired difference against `last` over matched seeds (the same "
        "reward model relabeled two ways; 95% percentile bootstrap).",
        ["task", "model", "readout", "seeds", "IQL score", "Spearman step", "segment", "return", "minus `last`",
         "95% CI"], body)


MARKOVIAN_REFERENCE = "mr"
"""The model the sequence models are held against (one reward per transition: no readout to choose)."""
MR_MARGIN = 10.0
"""Points within which a sequence model's mean score counts as MR's level (issue 18's bar)."""


@dataclass
class ModelChoice:
    """The readouts of one sequence model over the tasks where it has all of them."""

    model: str
    tasks: int
    means: dict[str, float]
    """Each readout's mean over those tasks of the mean over seeds."""
    own_best: str
    against_best: tuple[float, tuple[float, float] | None, int] | None = None
    """Its own best readout minus the overall best, over matched (task, seed) runs: (mean, 95% CI, matched); None
    where its best is the overall best."""
    chosen: str = ""
    """Its own best where that beats the overall best with a 95% interval above 0 (the models differ), else the
    overall best."""


@dataclass
class MRGap:
    """A sequence model with its chosen readout against MR on one task."""

    task: str
    model: str
    readout: str
    score: float
    mr: float
    matched: int
    ci: tuple[float, float] | None
    """95% bootstrap interval of the paired (same seed) difference; None under two matched seeds."""

    @property
    def gap(self) -> float:
        return self.score - self.mr

    @property
    def within(self) -> bool:
        return abs(self.gap) <= MR_MARGIN

    @property
    def verdict(self) -> str:
        """`yes` within MR_MARGIN of MR; otherwise `no: above` or `no: below` (a gap above MR is no shortfall)."""
        if self.within:
            return "yes"
        return "no: above" if self.gap > 0 else "no: below"


@dataclass
class ReadoutChoice:
    """Which readout the data choose: the best mean IQL score over the sequence models and tasks that have every
    readout (a balanced set, so a readout is not favoured by the tasks it happens to have run on), per model where
    the models differ, and how far each model's chosen readout stays from MR."""

    pairs: int
    """(task, model) pairs that have every readout."""
    means: dict[str, float]
    best: str
    models: list[ModelChoice]
    mr_gaps: list[MRGap]
    beyond: list[str] = field(default_factory=list)
    """Readouts with finished cells that the spec's grids do not name (a trial run with `--set readout=...`):
    shown in the readout table, left out of the choice, which compares the grid's readouts."""


def grid_readouts(spec: dict[str, Any]) -> set[str]:
    """The readouts a sweep spec's grids vary (none: the spec names no readout grid)."""
    return {r for grid in spec.get("grids", []) for r in grid.get("readout", [])}


def _by_task_seed(cells: dict[tuple[str, str, str], dict[int, float]], tasks: list[str], model: str,
                  readout: str) -> dict[tuple[str, int], float]:
    """One model and readout's scores by (task, seed) over `tasks`: what its readout choice pairs across tasks."""
    return {(t, s): v for t in tasks for s, v in cells[(t, model, readout)].items()}


def readout_choice(data: SweepData) -> ReadoutChoice | None:
    """The readout choice of a readout sweep over the readouts its spec's grids vary (all it has, where the spec
    names none); None where no (task, sequence model) pair has every one of them."""
    groups = _groups(data)
    found = {r for (_, _, r) in groups if r != NO_READOUT}
    compared = found & grid_readouts(data.spec) or found
    cells = {key: _seed_scores(rows) for key, rows in groups.items() if key[2] in compared | {NO_READOUT}}
    readouts = sorted(compared, key=lambda r: (r != BASE_READOUT, r))
    sequence = sorted({m for (_, m, r) in cells if r != NO_READOUT})
    pairs = sorted({(t, m) for (t, m, r) in cells if r != NO_READOUT
                    and all((t, m, other) in cells for other in readouts)})
    if not readouts or not pairs:
        return None

    def mean_over(keys: list[tuple[str, str]], readout: str) -> float:
        return float(np.mean([np.mean(list(cells[(t, m, readout)].values())) for t, m in keys]))

    means = {r: mean_over(pairs, r) for r in readouts}
    best = max(readouts, key=lambda r: means[r])
    models = []
    for model in sequence:
        keys = [(t, m) for t, m in pairs if m == model]
        if not keys:
            continue
        own = {r: mean_over(keys, r) for r in readouts}
        choice = ModelChoice(model, len(keys), own, max(readouts, key=lambda r: own[r]))
        choice.chosen = best
        if choice.own_best != best:
            tasks = [t for t, _ in keys]
            diff = paired(_by_task_seed(cells, tasks, model, choice.own_best), _by_task_seed(cells, tasks, model, best))
            ci = diff.ci
            choice.against_best = (diff.mean, ci, diff.n) if diff.n else None
            if ci is not None and ci[0] > 0:
                choice.chosen = choice.own_best
        models.append(choice)
    gaps = []
    for task in data.tasks():
        mr = cells.get((task, MARKOVIAN_REFERENCE, NO_READOUT))
        if not mr:
            continue
        for choice in models:
            mine = cells.get((task, choice.model, choice.chosen))
            if mine:
                diff = paired(mine, mr)
                gaps.append(MRGap(task, choice.model, choice.chosen, float(np.mean(list(mine.values()))),
                                  float(np.mean(list(mr.values()))), diff.n, diff.ci))
    return ReadoutChoice(len(pairs), means, best, models, gaps, sorted(found - compared))


def _ci(ci: tuple[float, float] | None) -> str:
    return "-" if ci is None else f"{ci[0]:+.1f} to {ci[1]:+.1f}"


def readout_choice_markdown(choice: ReadoutChoice) -> list[str]:
    readouts = list(choice.means)
    ranking = ", ".join(f"`{r}` {choice.means[r]:.1f}" for r in sorted(readouts, key=lambda r: -choice.means[r]))
    body = []
    for m in choice.models:
        against = "-" if m.against_best is None else f"{m.against_best[0]:+.1f} ({m.against_best[2]})"
        body.append([m.model, str(m.tasks), *(f"{m.means[r]:.1f}" for r in readouts), m.own_best, against,
                     _ci(None if m.against_best is None else m.against_best[1]), f"**{m.chosen}**"])
    md = markdown_section(
        "Readout choice",
        f"The readout with the best mean IQL score over the {choice.pairs} (task, sequence model) pairs that have "
        f"every readout (mean over seeds, then over pairs): {ranking}; the data choose **`{choice.best}`**. A model "
        "keeps its own best readout only where it beats that one over matched (task, seed) runs with a 95% "
        "bootstrap interval above 0 (the models differ); otherwise it takes the overall choice."
        + ("" if not choice.beyond else " Left out: " + ", ".join(f"`{r}`" for r in choice.beyond)
           + " (cells run beyond the spec's grid; the readout table shows them)."),
        ["model", "tasks", *(f"`{r}`" for r in readouts), "its best", "minus the overall best", "95% CI",
         "chosen"], body)
    if choice.mr_gaps:
        md += markdown_section(
            "Sequence models against MR",
            f"Each sequence model relabeled with its chosen readout against MR (one reward per transition), per "
            f"task: mean scores over seeds, the gap, the paired difference's 95% bootstrap interval over matched "
            f"seeds, and whether the gap is within {MR_MARGIN:g} points.",
            ["task", "model", "readout", "score", "MR", "gap", "matched", "95% CI", f"within {MR_MARGIN:g}"],
            [[g.task, g.model, g.readout, f"{g.score:.1f}", f"{g.mr:.1f}", f"{g.gap:+.1f}", str(g.matched),
              _ci(g.ci), g.verdict] for g in choice.mr_gaps])
    return md
