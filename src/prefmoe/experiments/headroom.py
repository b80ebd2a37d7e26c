"""Headroom: whether a task can rank reward models at a budget.

A comparison of reward models means something only where a policy trained on the true reward clearly beats what
needs no reward: IQL on a constant reward (`zero`: what the data's terminals and behaviour teach) and behaviour
cloning (`bc`). Per task, headroom = oracle - max(zero, BC) in points of the task's metric. A task below
HEADROOM_THRESHOLD ranks noise; one within HEADROOM_MARGIN of it on fewer than three seeds gets seeds 1-2 before
it is called either way. Intervals: one seed gives its final evaluation's 95% interval (over episodes); several
give a t interval over the seeds' scores (a success rate's cut to 0-100). Seeds share more than their scores' spread
shows (the data, the evaluation's starts), so the headroom is also paired by seed: oracle_s - max(zero_s, BC_s) on
each seed that has all three, with its t interval over those seeds.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from prefmoe.data.summary import behaviour_score
from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD, SUCCESS_RATE, get_task
from prefmoe.experiments.pipeline import BC, ORACLE, ZERO
from prefmoe.experiments.report_tables import markdown_section, number
from prefmoe.experiments.spec import cell_parts
from prefmoe.experiments.statistics import paired

if TYPE_CHECKING:
    from prefmoe.experiments.sweep_data import Row, SweepData

METHODS = (ORACLE, ZERO, BC)
HEADROOM_THRESHOLD = 10.0
"""Points of headroom a task needs before its policy scores can rank reward models."""
HEADROOM_MARGIN = 10.0
"""Within this many points of the threshold, a task gets three seeds before it is called."""
SEEDS_TO_CALL = 3


@dataclass(frozen=True)
class Estimate:
    """A method's score on a task: mean over seeds and its 95% interval."""

    mean: float
    lo: float
    hi: float
    seeds: int
    episodes: int


@dataclass
class HeadroomRow:
    task: str
    behaviour: float | None
    """The behaviour data's score in the task's metric (success % or normalized score)."""
    estimates: dict[str, Estimate | None] = field(default_factory=dict)
    headroom: float | None = None
    separated: bool | None = None
    """The oracle's interval lies wholly above the best no-reward method's."""
    paired: Estimate | None = None
    """oracle_s - max(zero_s, BC_s) over the seeds that have all three methods (two or more), its t interval."""
    verdict: str = ""


def estimate(rows: list[Row]) -> Estimate | None:
    """Mean and 95% interval of finished runs' final scores (one seed: the evaluation's own interval). A success
    rate's t interval is cut to 0-100, where its mean lies: with three seeds the t interval of scattered rates
    reaches past both ends (the cut only removes values the mean cannot take, so its coverage is not less)."""
    done = [r for r in rows if r.score is not None]
    if not done:
        return None
    scores = np.array([r.score for r in done], dtype=np.float64)
    episodes = sum(int(r.evaluation.get("episodes") or 0) for r in done)
    if len(done) == 1:
        ci = done[0].evaluation.get("ci95") or [scores[0], scores[0]]
        return Estimate(float(scores[0]), float(ci[0]), float(ci[1]), 1, episodes)
    rates = all(r.evaluation.get("metric") == SUCCESS_RATE for r in done)
    return _t_estimate(scores, episodes, bounds=(0.0, 100.0) if rates else None)


def _t_estimate(values: np.ndarray, episodes: int, bounds: tuple[float, float] | None = None) -> Estimate:
    half = float(stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values)))
    mean = float(values.mean())
    lo, hi = mean - half, mean + half
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return Estimate(mean, lo, hi, len(values), episodes)


def paired_headroom(methods: dict[str, list[Row]]) -> Estimate | None:
    """The headroom per seed, oracle_s - max(zero_s, BC_s), over the seeds where every method with a finished run
    finished (a method that only failed is left out, as the unpaired floor leaves it); None under two such seeds.
    Each seed's own better floor makes it the stricter of the two readings."""
    scores = {m: {r.seed: r.score for r in methods.get(m, []) if r.score is not None} for m in METHODS}
    scores = {m: by_seed for m, by_seed in scores.items() if by_seed}
    if ORACLE not in scores or len(scores) < 2:
        return None
    floors = [by_seed for m, by_seed in scores.items() if m != ORACLE]
    floor = {s: max(f[s] for f in floors) for s in set.intersection(*(set(f) for f in floors))}
    h = paired(scores[ORACLE], floor)
    return _t_estimate(h.diffs, 0) if h.n >= 2 else None


def _ranking_qualifier(row: HeadroomRow) -> str:
    """How a task with headroom ranks: by separate intervals, by seed only, or with its intervals overlapping."""
    if row.separated:
        return ""
    if row.paired is not None and row.paired.lo > 0:
        return " (paired by seed)"
    return " (intervals overlap)"


def _behaviour(rows: list[Row]) -> float | None:
    return next((score for r in rows if (score := behaviour_score(r.dataset)) is not None), None)


def headroom_rows(data: SweepData) -> list[HeadroomRow]:
    """One row per task that has an oracle cell (run or not) and a zero or BC cell; [] for other sweeps."""
    by_task: dict[str, dict[str, list[Row]]] = defaultdict(lambda: defaultdict(list))
    for row in data.rows:
        if row.model in METHODS:
            by_task[row.task][row.model].append(row)
    out = []
    for task in data.tasks():
        methods = by_task.get(task, {})
        if ORACLE not in methods or not ({ZERO, BC} & set(methods)):
            continue
        row = HeadroomRow(task, _behaviour([r for rows in methods.values() for r in rows]))
        row.estimates = {m: estimate(methods.get(m, [])) for m in METHODS}
        oracle = row.estimates[ORACLE]
        floor = [e for m, e in row.estimates.items() if m != ORACLE and e is not None]
        if oracle is None or not floor:
            reasons = {r.reason_line for rows in methods.values() for r in rows if r.reason}
            row.verdict = "; ".join(sorted(reasons)) or "not run yet"
            out.append(row)
            continue
        best = max(floor, key=lambda e: e.mean)
        row.headroom = oracle.mean - best.mean
        row.separated = oracle.lo > best.hi
        row.paired = paired_headroom(methods)
        seeds = min(e.seeds for e in [oracle, *floor])
        if abs(row.headroom - HEADROOM_THRESHOLD) < HEADROOM_MARGIN and seeds < SEEDS_TO_CALL:
            counts = ", ".join(f"{m} {e.seeds}" for m, e in row.estimates.items() if e is not None)
            row.verdict = f"within {HEADROOM_MARGIN:g} of the threshold, seeds {counts}: add seeds 1-2"
        elif row.headroom >= HEADROOM_THRESHOLD:
            row.verdict = "ranks reward models" + _ranking_qualifier(row)
        else:
            row.verdict = "no headroom at this budget"
        out.append(row)
    if out:  # the spec's tasks that have no record yet (queued): listed so the table shows the whole plan
        listed = {r.task for r in out}
        asked = [p for p in map(cell_parts, data.spec.get("cells", [])) if p is not None]
        queued = dict.fromkeys(task for task, model, _ in asked if model in METHODS)
        out += [HeadroomRow(t, None, verdict="not run yet") for t in queued if t not in listed]
        domains = (LOCOMOTION, ANTMAZE, METAWORLD)
        out.sort(key=lambda r: domains.index(get_task(r.task).domain))  # stable: spec order within a domain
    return out


def headroom_markdown(rows: list[HeadroomRow]) -> list[str]:
    """The report's headroom section: the table, the threshold rule and the command that adds seeds."""

    def cell(e: Estimate | None) -> str:
        return "-" if e is None else f"{e.mean:.1f} [{e.lo:.1f}, {e.hi:.1f}] ({e.seeds} s.)"

    lines = markdown_section(
        "Headroom",
        f"Headroom = oracle - max(zero, BC), in points of the task's metric (success % on MetaWorld, normalized "
        f"score elsewhere); a task needs {HEADROOM_THRESHOLD:g} points before its policy scores can rank reward "
        f"models. Each method: final score, 95% interval (one seed: over its evaluation episodes; several: a t "
        f"interval over seeds, a success rate's cut to 0-100), seeds. 'separated': the oracle's interval lies "
        f"above the better no-reward method's. 'paired by seed': oracle - max(zero, BC) seed by seed, its mean "
        f"and t interval over the seeds that have all three (where the oracle's interval overlaps, a paired "
        f"interval above 0 still ranks).",
        ["task", "behaviour data", "oracle", "zero", "BC", "headroom", "paired by seed", "separated", "verdict"],
        [[r.task, number(r.behaviour), *(cell(r.estimates.get(m)) for m in METHODS),
          "-" if r.headroom is None else f"**{r.headroom:+.1f}**",
          "-" if r.paired is None else f"{r.paired.mean:+.1f} [{r.paired.lo:+.1f}, {r.paired.hi:+.1f}] "
                                       f"({r.paired.seeds} s.)",
          "-" if r.separated is None else ("yes" if r.separated else "no"), r.verdict] for r in rows])
    more = [r.task for r in rows if r.verdict.endswith("add seeds 1-2")]
    ranked = [r.task for r in rows if r.verdict.startswith("ranks")]
    lines += [f"Tasks that rank reward models: {len(ranked)} ({', '.join(ranked) or 'none yet'})."]
    if more:
        lines += ["", "Seeds 1-2 for the tasks near the threshold: `prefmoe bench headroom --seeds 1 2 --tasks "
                  f"{' '.join(more)} --out FOLDER`."]
    return lines + [""]
