"""The paper's claims set against a sweep's numbers, claim by claim, each with a 95% interval and a verdict.

Two kinds: Table 1's orderings (each the paper argues, `TABLE1_PAIRS`: the two methods' difference in domain
average over the tasks both have, against the paper's difference over the same tasks) and the ablations
(`published.PUBLISHED_CLAIMS`: the K gains, noise retention and loss per flip step, the annotator-pool curve).
Domain averages hold the tasks fixed and resample their seeds (`statistics.stratified_bootstrap`): the intervals
say how far another draw of seeds could move our number, not how another choice of tasks would.
"""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from prefmoe.envs.tasks import LOCOMOTION, get_task
from prefmoe.experiments.published import PUBLISHED_CLAIMS, PublishedClaim, published
from prefmoe.experiments.statistics import MIN_PAIRS_FOR_CI, column_family, stratified_bootstrap
from prefmoe.experiments.sweep_data import DOMAIN_NAMES, DOMAINS, PREFMOE, SweepData, fmt_value

TABLE1_MODELS = ("mr", "rime", "prefmmt", PREFMOE)
"""The methods the paper's Table 1 prints, in its column order."""
TABLE1_PAIRS = ((PREFMOE, "prefmmt"), (PREFMOE, "rime"), (PREFMOE, "mr"), ("prefmmt", "rime"), ("prefmmt", "mr"))
"""The orderings the paper argues from Table 1 (PrefMoE first in every domain, PrefMMT, the sequence model, above
the per-step and denoising baselines), as (higher, lower); RIME against MR it leaves open, so no claim is made."""

Scores = dict[tuple[str, int], float]
"""(task, seed) -> score of one column."""


@dataclass(frozen=True)
class Claim:
    """One claim: the paper's number (or only its direction), ours with its interval, and what they add up to."""

    kind: str
    """`Table 1`, or the ablated setting's name."""
    domain: str
    name: str
    paper: float | None
    direction: int
    """The sign the paper claims against `null`: +1 above, -1 below, 0 no change."""
    null: float
    ours: float
    ci: tuple[float, float] | None
    runs: int
    """Matched runs: (task, seed) pairs that have every quantity the claim needs."""
    tasks: tuple[str, ...]
    metric: str
    ratio: bool = False
    """Whether the statistic is a ratio (a retention, or a gap between two): printed with two decimals."""

    @property
    def verdict(self) -> str:
        """`agrees` (the interval lies on the paper's side of the null), `reversed` (on the other side),
        `not separated` (it holds the null while the paper claims a direction), `no change detected` (it holds the
        null where the paper claims no change: consistent with it, not a proof of it, which would need an
        equivalence margin), `changes` (it excludes the null where the paper claims none), or `too few runs`."""
        if self.ci is None or self.runs < MIN_PAIRS_FOR_CI:
            return "too few runs"
        lo, hi = self.ci
        side = 1 if lo > self.null else -1 if hi < self.null else 0
        if side == 0:
            return "no change detected" if self.direction == 0 else "not separated"
        if self.direction == 0:
            return "changes"
        return "agrees" if side == self.direction else "reversed"

    @property
    def paper_inside(self) -> bool | None:
        """Whether the paper's number lies in our interval (None without either)."""
        if self.paper is None or self.ci is None:
            return None
        return self.ci[0] <= self.paper <= self.ci[1]


def _scores(data: SweepData) -> dict[str, Scores]:
    """column -> (task, seed) -> score, finished cells with a finite score only."""
    out: dict[str, Scores] = defaultdict(dict)
    for row in data.rows:
        if row.score is not None and np.isfinite(row.score):
            out[row.column][(row.task, row.seed)] = row.score
    return out


def _groups(series: list[Scores], tasks: list[str], min_runs: int) -> tuple[list[np.ndarray], list[str]]:
    """Per task (in order) the runs every series has, as an array (runs, len(series)); a task with fewer than
    `min_runs` drops."""
    groups, kept = [], []
    for task in tasks:
        seeds = sorted(set.intersection(*({s for t, s in scores if t == task} for scores in series)))
        if len(seeds) >= min_runs:
            groups.append(np.array([[scores[(task, s)] for scores in series] for s in seeds], dtype=np.float64))
            kept.append(task)
    return groups, kept


def _claim(kind: str, domain: str, name: str, paper: float | None, direction: int, null: float,
           series: list[Scores], tasks: list[str], statistic: Callable[[np.ndarray], np.ndarray],
           metric: str, ratio: bool = False) -> Claim | None:
    """The claim over the tasks with at least two matched runs (one run cannot show how far its task's seeds
    move the average); only where no task has two, over those with one, without an interval. None where no task
    has a run or the statistic is undefined (a ratio over a score <= 0)."""
    groups, kept = _groups(series, tasks, min_runs=2)
    if not groups:
        groups, kept = _groups(series, tasks, min_runs=1)
    if not groups:
        return None
    ours, ci = stratified_bootstrap(groups, statistic)
    if not np.isfinite(ours):
        return None
    return Claim(kind, domain, name, paper, direction, null, ours, ci, sum(len(g) for g in groups), tuple(kept),
                 metric, ratio)


def _domain_tasks(data: SweepData) -> dict[str, list[str]]:
    """domain -> the sweep's tasks of it, in the report's order."""
    by_domain: dict[str, list[str]] = defaultdict(list)
    for task in data.tasks():
        by_domain[get_task(task).domain].append(task)
    return {d: by_domain[d] for d in DOMAINS if d in by_domain}


def _model_columns(data: SweepData, scores: dict[str, Scores]) -> dict[str, str]:
    """Each paper model's column where the sweep has exactly one scored column of it (a sweep that varies a
    setting of the model has several: its Table 1 claims are not defined)."""
    columns: dict[str, set[str]] = defaultdict(set)
    for row in data.rows:
        if row.column in scores and row.model in TABLE1_MODELS:
            columns[row.model].add(row.column)
    return {m: next(iter(c)) for m, c in columns.items() if len(c) == 1}


def table1_claims(data: SweepData) -> list[Claim]:
    """Each of the paper's Table 1 orderings (`TABLE1_PAIRS`) per domain: our difference of domain averages over
    the tasks and seeds both methods have, against the paper's over the same tasks; no claim where the paper
    printed no number for one of those tasks or its gap there rounds to 0. A sweep of reward-model accuracy (stage
    `reward`) makes no Table 1 claim: the paper's are policy scores."""
    if data.stage != "all":
        return []
    scores = _scores(data)
    columns = _model_columns(data, scores)
    out = []
    for domain, tasks in _domain_tasks(data).items():
        for high, low in TABLE1_PAIRS:
            if low not in columns or high not in columns:
                continue
            claim = _claim("Table 1", domain, f"{high} minus {low}", None, 0, 0.0,
                           [scores[columns[high]], scores[columns[low]]], tasks, lambda m: m[..., 0] - m[..., 1],
                           "policy score")
            if claim is None:
                continue
            gaps = [published(t, high)[0] - published(t, low)[0] for t in claim.tasks
                    if published(t, high) and published(t, low)]
            if len(gaps) < len(claim.tasks) or round(float(np.mean(gaps)), 1) == 0:
                continue
            paper = float(np.mean(gaps))
            out.append(replace(claim, paper=paper, direction=int(np.sign(paper))))
    return out


def table1_orderings(data: SweepData) -> list[str]:
    """Per domain, the methods' averages in order over the tasks where every paper method the sweep has (and PT)
    has a score, ours and the paper's over the same tasks: the ordering the paper's Table 1 claims."""
    if data.stage != "all":
        return []
    scores = _scores(data)
    columns = _model_columns(data, scores)
    pt = {r.column for r in data.rows if r.model == "pt" and r.column in scores}
    if len(pt) == 1:
        columns["pt"] = next(iter(pt))
    out = []
    for domain, tasks in _domain_tasks(data).items():
        common = [t for t in tasks if all(any(k[0] == t for k in scores[c]) for c in columns.values())]
        if len(columns) < 2 or not common:
            continue
        ours = sorted(((np.mean([np.mean([v for (t, _), v in scores[c].items() if t == task]) for task in common]),
                        m) for m, c in columns.items()), reverse=True)
        paper = sorted(((np.mean([published(t, m)[0] for t in common]), m) for m in columns
                        if all(published(t, m) for t in common)), reverse=True)
        out.append(f"{DOMAIN_NAMES[domain]} ({len(common)} task{'s' if len(common) > 1 else ''}: "
                   f"{', '.join(common)}): ours " + " > ".join(f"{m} {v:.1f}" for v, m in ours)
                   + "; the paper's on the same tasks " + " > ".join(f"{m} {v:.1f}" for v, m in paper) + ".")
    return out


def _ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a / b, NaN where b <= 0 (a retention of a score at or below 0 means nothing)."""
    return np.where(b > 0, a / np.where(b > 0, b, 1.0), np.nan)


def _statistic(claim: PublishedClaim) -> tuple[Callable[[np.ndarray], np.ndarray], float]:
    """The claim's statistic over its quantities (the order `ablation_claims` builds them in) and its null."""
    if claim.statistic == "difference":
        return (lambda m: m[..., 1] - m[..., 0]), 0.0
    if claim.statistic == "retention":
        return (lambda m: _ratio(m[..., 1], m[..., 0])), 1.0
    if claim.statistic == "retention_gap":
        return (lambda m: _ratio(m[..., 1], m[..., 0]) - _ratio(m[..., 3], m[..., 2])), 0.0
    if claim.statistic == "slope":
        x = np.asarray(claim.values, dtype=np.float64)
        weights = (x - x.mean()) / np.sum((x - x.mean()) ** 2) * claim.step
        return (lambda m: m @ weights), 0.0
    raise ValueError(f"unknown claim statistic {claim.statistic!r}")


def ablation_claims(data: SweepData) -> list[Claim]:
    """The paper's ablation claims whose setting this sweep varies, per domain and per column family that holds
    the claim's model at every value it needs (`prefmoe` in an experts sweep; `prefmoe readout=window` where a
    readout is named too). The paper's numbers are D4RL Gym averages of the policy score: a claim in another domain
    or at stage `reward` (the reward model's accuracy) carries only the paper's direction."""
    scores = _scores(data)
    metric = data.metric_name
    out = []
    for claim in PUBLISHED_CLAIMS:
        if claim.setting not in data.varying:
            continue
        at_rest: dict[tuple[str, ...], dict[tuple[str, float], str]] = defaultdict(dict)
        for row in data.rows:
            value = row.config.get(claim.setting)
            if row.column in scores and value is not None:
                model, *rest = column_family(row.column, claim.setting).split(" ")
                at_rest[tuple(rest)][(model, round(float(value), 6))] = row.column
        needed = [(m, round(float(v), 6)) for m in claim.models for v in claim.values]
        statistic, null = _statistic(claim)
        for rest, at in sorted(at_rest.items()):
            if not all(k in at for k in needed):
                continue
            series = [scores[at[k]] for k in needed]
            label = claim.name + (f" ({' '.join(rest)})" if rest else "")
            for domain, tasks in _domain_tasks(data).items():
                comparable = domain == LOCOMOTION and data.stage == "all"
                found = _claim(claim.setting, domain, label, claim.paper if comparable else None, claim.direction,
                               null, series, tasks, statistic, metric, ratio=claim.statistic.startswith("retention"))
                if found is not None:
                    out.append(found)
    return out


def claims(data: SweepData) -> list[Claim]:
    """Every claim of the paper this sweep can speak to: Table 1's pairs, then the ablations'."""
    return table1_claims(data) + ablation_claims(data)


def claims_summary(found: list[Claim]) -> str:
    """One line: how many of the paper's claims this sweep agrees with, reverses, cannot separate, or has too few
    runs for."""
    counts: dict[str, int] = defaultdict(int)
    for c in found:
        counts[c.verdict] += 1
    parts = ", ".join(f"{n} {v}" for v, n in sorted(counts.items(), key=lambda kv: -kv[1]))
    return f"Against the paper ({len(found)} claims; section 'Against the paper'): {parts}."


def _number(v: float | None, ratio: bool) -> str:
    if v is None:
        return "-"
    return f"{v:+.2f}" if ratio else f"{v:+.1f}"


def claims_markdown(found: list[Claim]) -> str:
    """The claims as a Markdown table: what, where, the paper's number, ours with its interval, the verdict."""
    lines = ["| claim | domain (ours) | metric | paper | ours | 95% CI | runs (tasks) | paper in CI | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in found:
        paper = _number(c.paper, c.ratio) if c.paper is not None else {1: "up", -1: "down", 0: "flat"}[c.direction]
        ci = "-" if c.ci is None else f"{_number(c.ci[0], c.ratio)} to {_number(c.ci[1], c.ratio)}"
        inside = {None: "-", True: "yes", False: "no"}[c.paper_inside]
        lines.append(f"| {c.name} | {DOMAIN_NAMES.get(c.domain, c.domain)} | {c.metric} | {paper} | "
                     f"{_number(c.ours, c.ratio)} | {ci} | {c.runs} ({len(c.tasks)}) | {inside} | {c.verdict} |")
    return "\n".join(lines)


def claims_csv(found: list[Claim]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["kind", "domain", "claim", "metric", "paper", "direction", "null", "ours", "ci_low", "ci_high",
                "runs", "tasks", "paper_in_ci", "verdict"])
    for c in found:
        lo, hi = c.ci or ("", "")
        w.writerow([c.kind, c.domain, c.name, c.metric, "" if c.paper is None else f"{c.paper:.4f}", c.direction,
                    fmt_value(c.null), f"{c.ours:.4f}", lo if lo == "" else f"{lo:.4f}",
                    hi if hi == "" else f"{hi:.4f}", c.runs, " ".join(c.tasks),
                    "" if c.paper_inside is None else c.paper_inside, c.verdict])
    return buf.getvalue()
