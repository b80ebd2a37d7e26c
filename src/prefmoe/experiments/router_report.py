"""The router section of a report (issue 19): does a router variant route, and what does it cost in accuracy.

Per task, crowd (preset and assignment) and model (with the other settings that decide its reward model, such as
K), over seeds, each reward model once (cells that differ only after it, such as readouts, share it): validation
accuracy against the pool's Bayes ceiling, task-reward accuracy, routing mutual information, the AMI of the pair's
argmax expert with the latent type and with the annotator (and in how many seeds it exceeds its permutation null's
95th percentile), and the router diagnostics of the reward eval JSON (prefmoe.training.router_diagnostics):
context spread, gate entropy, expert correlation and spread, and the router's gradient norm over the experts'. A
model counts as routing on a crowd when its routing MI is at least ROUTES_MI in every seed and its AMI with the
type beats the null's 95th percentile in every seed.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from prefmoe.experiments.record_schema import DIAGNOSTICS
from prefmoe.experiments.report_tables import markdown_section, number
from prefmoe.experiments.sweep_data import column_label, reward_models

if TYPE_CHECKING:
    from prefmoe.experiments.sweep_data import Row, SweepData

ROUTES_MI = 0.1
"""Routing mutual information (nats) a variant needs in every seed to count as routing (issue 19's bar)."""
CROWD_FIELDS = ("crowd", "assignment")
"""The settings the crowd column names; the model column names the others that decide the reward model (K, say)."""


@dataclass
class RouterRow:
    task: str
    crowd: str
    """`<crowd preset> / <assignment>`."""
    model: str
    seeds: int
    means: dict[str, float | None] = field(default_factory=dict)
    """Mean over seeds of each number (None where no seed has it)."""
    above_null: dict[str, int] = field(default_factory=dict)
    """Per truth (`type`, `annotator`): seeds whose AMI exceeds its null's 95th percentile."""
    routes: bool = False
    """Routing MI >= ROUTES_MI and AMI(type) above its null's 95th percentile in every seed."""


def _numbers(row: Row) -> dict[str, float | None]:
    reward = row.reward
    routing = reward.get("routing") or {}
    grads = routing.get("gradient_norms") or {}
    out: dict[str, float | None] = {k: reward.get(k) for k in ("val_accuracy", "bayes_ceiling", "gt_accuracy")}
    out["mutual_information"] = routing.get("mutual_information")
    out["ami_type"] = routing.get("ami_type")
    out["ami_annotator"] = routing.get("ami_annotator")
    out.update({k: routing.get(k) for k in DIAGNOSTICS})
    out["router_to_experts"] = grads.get("router_to_experts")
    return out


def _above_null(row: Row, truth: str) -> bool:
    routing = row.reward.get("routing") or {}
    ami, null = routing.get(f"ami_{truth}"), routing.get(f"ami_{truth}_null")
    p95 = None if null is None else null.get("null_p95")
    return ami is not None and p95 is not None and float(ami) > float(p95)


def router_rows(data: SweepData) -> list[RouterRow]:
    """Rows for a sweep whose routing blocks carry the router diagnostics; [] otherwise."""
    if not any("expert_correlation" in (r.reward.get("routing") or {}) for r in data.rows if r.reward):
        return []
    groups: dict[tuple[str, str, str], list[Row]] = defaultdict(list)
    for (task, setting, model), seeds in reward_models(data).items():  # one reward model per seed
        row = next(iter(seeds.values()))
        crowd = f"{row.config.get('crowd')} / {row.config.get('assignment')}"
        label = column_label(model, tuple((k, v) for k, v in setting if k not in CROWD_FIELDS))
        groups[(task, crowd, label)] += seeds.values()
    task_order = {t: i for i, t in enumerate(data.tasks())}
    out = []
    for (task, crowd, model), rows in sorted(groups.items(), key=lambda kv: (task_order[kv[0][0]], kv[0][1])):
        entry = RouterRow(task, crowd, model, len(rows))
        numbers = [_numbers(r) for r in rows]
        for key in numbers[0]:
            vals = [float(n[key]) for n in numbers if n[key] is not None]
            entry.means[key] = float(np.mean(vals)) if vals else None
        entry.above_null = {t: sum(_above_null(r, t) for r in rows) for t in ("type", "annotator")}
        mis = [n["mutual_information"] for n in numbers]
        entry.routes = (all(m is not None and m >= ROUTES_MI for m in mis)
                        and entry.above_null["type"] == len(rows))
        out.append(entry)
    return out


def router_findings(rows: list[RouterRow]) -> list[str]:
    """Per crowd: the models that route by the bar of the module docstring, and the paper router's numbers."""
    lines = []
    for crowd in dict.fromkeys(r.crowd for r in rows):
        here = [r for r in rows if r.crowd == crowd]
        routing = [r.model for r in here if r.routes]
        paper = next((r for r in here if r.model == "prefmoe"), None)
        text = f"{crowd}: " + (f"routes (MI >= {ROUTES_MI} and AMI(type) above the null in every seed): "
                               f"{', '.join(routing)}" if routing else f"no model routes by MI >= {ROUTES_MI} with "
                               "AMI(type) above the null in every seed")
        if paper is not None:
            text += (f"; the paper router: MI {number(paper.means.get('mutual_information'), 4)}, expert correlation "
                     f"{number(paper.means.get('expert_correlation'), 3)}, router / experts gradient "
                     f"{number(paper.means.get('router_to_experts'), 3)}")
        lines.append(text)
    return lines


def router_markdown(rows: list[RouterRow]) -> list[str]:
    return markdown_section(
        "Router",
        "Per crowd (preset / assignment) and model, means over seeds: validation accuracy and the pool's Bayes "
        "ceiling (%), task-reward accuracy (%), routing mutual information (nats; log K at most), the AMI of "
        "each pair's argmax expert with the latent type and with the annotator (seeds above the permutation "
        "null's 95th percentile in brackets), and the router diagnostics: context spread (across-segment std "
        "of c over its mean norm), mean per-segment gate entropy and entropy of the mean gate (nats), mean "
        "pairwise correlation of the experts' scores, gate-weighted expert spread over the mixture's spread, "
        "and the router's gradient norm over the experts' (final model, evaluated labels).",
        ["task", "crowd", "model", "seeds", "val acc", "ceiling", "task acc", "MI", "AMI type", "AMI ann",
         "ctx spread", "H(g)", "H(mean g)", "expert corr", "expert spread", "grad router/experts", "routes"],
        [[r.task, r.crowd, r.model, str(r.seeds), number(r.means["val_accuracy"], 1, 100),
          number(r.means["bayes_ceiling"], 1, 100), number(r.means["gt_accuracy"], 1, 100),
          number(r.means["mutual_information"], 4), f"{number(r.means['ami_type'], 3)} ({r.above_null['type']})",
          f"{number(r.means['ami_annotator'], 3)} ({r.above_null['annotator']})",
          *(number(r.means[k], 3) for k in (*DIAGNOSTICS, "router_to_experts")),
          "yes" if r.routes else "no"] for r in rows],
        notes=router_findings(rows))
