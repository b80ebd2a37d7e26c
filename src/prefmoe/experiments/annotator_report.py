"""Annotator-aware reward models in a sweep: do they use who labeled what?

Per task and crowd setting (the cells' non-model settings in the report columns' words, e.g. `crowd=10
assignment=random`), one row per
model over its seeds:
- validation accuracy (an annotator-aware model predicts each label with its annotator's membership; a content-only
  model has no choice) against the Bayes ceiling of the same labels, and the share of the gap between the best
  content-only model of that setting and the ceiling that the row closes;
- for annotator-aware models: the accuracy with every label predicted by the population mixture (as for an unknown
  annotator), the AMI between each annotator's argmax membership and its latent type with the number of seeds above
  the permutation null's 95th percentile, the share of confident annotators, and the task-reward accuracy of each
  relabeling reward (population mixture, majority expert, each expert).

A row is one reward model per seed: cells that differ only after the reward model (`relabel_reward`, the readout,
the stage) train the same one, so they count once and their settings are not part of the row's.

An expert's index means nothing across seeds (any permutation of the experts is the same model), so experts are
averaged under a name that does: on a simulated crowd, the group of latent types that holds at least two thirds of
its annotators (`types 0+4+5`: types whose criteria the labels cannot tell apart form one group, `type_groups`;
`mixed` where no group does), else its rank by population weight (`rank 1` the largest). A name held in fewer seeds
than the row's says so.
"""

from __future__ import annotations

import functools
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING, Any

import numpy as np

from prefmoe.experiments.report_tables import markdown_section, number
from prefmoe.experiments.sweep_data import reward_models, setting_words

if TYPE_CHECKING:
    from prefmoe.experiments.sweep_data import Row, SweepData


@dataclass
class AnnotatorRow:
    task: str
    setting: str
    """The cells' non-model settings, as `short=value` words (`sweep_data.setting_words`)."""
    model: str
    seeds: int
    val_accuracy: float | None
    bayes_ceiling: float | None
    gt_accuracy: float | None
    aware: bool
    """True when the model keeps per-annotator memberships (its cells carry an `annotators` block)."""
    gap_closed: float | None = None
    """(val - best content-only val) / (ceiling - best content-only val) in this setting; None for content models."""
    population_accuracy: float | None = None
    ami_type: list[float] = field(default_factory=list)
    """Per seed: AMI between argmax membership and latent type (annotator level)."""
    ami_above_null: int = 0
    """Seeds whose AMI exceeds its permutation null's 95th percentile."""
    ami_ceiling: float | None = None
    """The AMI with the type of a model that recovers exactly the types the pool's labels can tell apart."""
    confident_share: float | None = None
    reward_gt_accuracy: dict[str, float] = field(default_factory=dict)
    """Per relabeling reward (`population`, `majority`, experts by `expert_names`): task-reward accuracy, mean over
    seeds."""
    reward_seeds: dict[str, int] = field(default_factory=dict)
    """Per relabeling reward: the seeds it is averaged over."""


def annotator_rows(data: SweepData) -> list[AnnotatorRow]:
    """Rows for every (task, setting) in which some finished cell is annotator-aware; [] when none is."""
    groups: dict[tuple[str, str], dict[str, dict[int, Row]]] = defaultdict(dict)
    for (task, reward_setting, model), seeds in reward_models(data).items():
        setting = " ".join(setting_words(model, reward_setting))
        groups[(task, setting)][model] = seeds
    out: list[AnnotatorRow] = []
    for (task, setting), models in groups.items():
        if not any(r.reward.get("annotators") for seeds in models.values() for r in seeds.values()):
            continue
        entries = [_entry(task, setting, model, list(seeds.values())) for model, seeds in models.items()]
        content = [e.val_accuracy for e in entries if not e.aware and e.val_accuracy is not None]
        best = max(content) if content else None
        for e in entries:
            if e.aware and best is not None and e.val_accuracy is not None and e.bayes_ceiling is not None \
                    and e.bayes_ceiling > best:
                e.gap_closed = (e.val_accuracy - best) / (e.bayes_ceiling - best)
        out += sorted(entries, key=lambda e: (e.aware, e.model))
    return out


def annotator_markdown(rows: list[AnnotatorRow]) -> list[str]:
    pct = functools.partial(number, digits=1, scale=100)  # a fraction as percent
    body = []
    for r in rows:
        gap = "-" if r.gap_closed is None else f"{100 * r.gap_closed:.0f}%"
        ami = ", ".join(f"{a:.2f}" for a in r.ami_type) or "-"
        above = f"{r.ami_above_null} of {len(r.ami_type)}" if r.ami_type else "-"
        ceiling = "-" if r.ami_ceiling is None else f"{r.ami_ceiling:.2f}"
        rewards = "; ".join(f"{k} {pct(v)}" + ("" if r.reward_seeds.get(k, r.seeds) == r.seeds else
                                                 f" ({r.reward_seeds[k]} of {r.seeds} seeds)")
                            for k, v in r.reward_gt_accuracy.items()) or pct(r.gt_accuracy)
        body.append([r.task, r.setting or "-", r.model, str(r.seeds), pct(r.val_accuracy), pct(r.bayes_ceiling),
                     gap, pct(r.population_accuracy), ami, ceiling, above, pct(r.confident_share), rewards])
    return markdown_section(
        "Annotator-aware models",
        "Validation accuracy (an annotator-aware model predicts each label with its annotator's membership) "
        "against the Bayes ceiling of the same labels, the share of the gap between the best content-only "
        "model of the setting and the ceiling closed, the same model predicting every label with its "
        "population mixture, the AMI of each annotator's argmax membership with its latent type (per seed; "
        "seeds above the permutation null's 95th percentile) and the most it can reach on the pool (the AMI of "
        "a model that recovers exactly the groups of types whose noiseless criteria prefer alike on 98% of the "
        "pairs or more: types the labels cannot tell apart), the share of annotators with a membership of "
        "0.9 or more, and the task-reward accuracy of each relabeling reward (an expert named by the group of "
        "latent types that holds two thirds of its annotators or more, `mixed` where none does, or by its rank in "
        "population weight: its index differs between seeds). "
        "Means over seeds, in %.",
        ["task", "setting", "model", "seeds", "val accuracy", "Bayes ceiling", "gap closed", "population mixture",
         "AMI with type", "AMI ceiling", "above null", "confident", "task-reward accuracy"], body)


def _entry(task: str, setting: str, model: str, rows: list[Row]) -> AnnotatorRow:
    blocks = [r.reward["annotators"] for r in rows if r.reward.get("annotators")]
    entry = AnnotatorRow(task, setting, model, len(rows), _mean(r.reward.get("val_accuracy") for r in rows),
                         _mean(r.reward.get("bayes_ceiling") for r in rows),
                         _mean(r.reward.get("gt_accuracy") for r in rows), aware=bool(blocks))
    if not blocks:
        return entry
    entry.population_accuracy = _mean(b.get("population_accuracy") for b in blocks)
    entry.confident_share = _mean(b.get("confident_share") for b in blocks)
    entry.ami_ceiling = _mean(b.get("ami_type_ceiling") for b in blocks)
    for b in blocks:
        if b.get("ami_type") is None:
            continue
        entry.ami_type.append(float(b["ami_type"]))
        null = b.get("ami_type_null") or {}
        if null.get("null_p95") is not None and b["ami_type"] > null["null_p95"]:
            entry.ami_above_null += 1
    values: dict[str, list[float]] = defaultdict(list)
    for b in blocks:
        names = expert_names(b)
        for name, reward in b.get("rewards", {}).items():
            if reward.get("gt_accuracy") is not None:
                values[names.get(name, name)].append(float(reward["gt_accuracy"]))
    for name in sorted(values, key=_reward_order):
        entry.reward_gt_accuracy[name] = float(np.mean(values[name]))
        entry.reward_seeds[name] = len(values[name])
    return entry


SHARED_REWARDS = ("population", "majority")


def _reward_order(name: str) -> tuple[int, str]:
    """The rewards every annotator's criterion enters first (population, majority), then the experts by name."""
    return (SHARED_REWARDS.index(name) if name in SHARED_REWARDS else len(SHARED_REWARDS), name)


PURE_SHARE = Fraction(2, 3)
"""The share of an expert's annotators one group of types must hold for the expert to bear that group's name."""


def expert_names(block: dict[str, Any]) -> dict[str, str]:
    """`expert-k` -> a name meaning the same expert in every seed: the group of latent types (`type_groups`: types
    the labels cannot tell apart share a group; each type its own without it) that holds at least PURE_SHARE of the
    annotators whose argmax membership it is (`types 0+4+5`; `mixed` where no group does, `no annotator` for one
    that holds none), or where some annotator's type is unknown (-1: a crowd file) its rank by population weight
    (`rank 1` is the largest). Where experts of one seed share a name, the second largest by population weight gets
    `#2`, the third `#3`, ..."""
    experts = sorted((k for k in block.get("rewards", {}) if k.startswith("expert-")), key=lambda k: int(k[7:]))
    annotators = block.get("annotators") or []
    typed = bool(annotators) and all(a.get("type", -1) >= 0 for a in annotators)  # -1: no latent type known
    weights = block.get("population") or []
    by_weight = sorted(experts, key=lambda k: -weights[int(k[7:])] if int(k[7:]) < len(weights) else 0.0)
    names: dict[str, str] = {}
    if typed:
        groups = list(block.get("type_groups") or [])  # type -> its group

        def group(t: int) -> tuple[int, ...]:
            """The types of t's group, sorted."""
            return tuple(u for u, g in enumerate(groups) if g == groups[t]) if t < len(groups) else (t,)

        for key in experts:
            held = Counter(group(int(a["type"])) for a in annotators if a.get("expert") == int(key[7:]))
            if not held:
                names[key] = "no annotator"
                continue
            top, n = max(held.items(), key=lambda kv: (kv[1], [-t for t in kv[0]]))
            pure = n >= PURE_SHARE * sum(held.values())  # exact: 2 of 3 counts
            names[key] = "types " + "+".join(map(str, top)) if pure else "mixed"
    else:
        names = {key: f"rank {i + 1}" for i, key in enumerate(by_weight)}
    seen: dict[str, int] = defaultdict(int)
    for key in by_weight:
        seen[names[key]] += 1
        if seen[names[key]] > 1:
            names[key] = f"{names[key]} #{seen[names[key]]}"
    return names


def _mean(values: Any) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return float(np.mean(vals)) if vals else None
