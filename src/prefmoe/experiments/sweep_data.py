"""A sweep folder as data: one `Row` per cell (its settings, status, scores and metrics), the settings that vary
across the cells, and the column each cell belongs to (`prefmoe K=2`, `mr flip=0.1`)."""

from __future__ import annotations

import json
import re
from collections import defaultdict
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from prefmoe.atomic import read_json
from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD, get_task
from prefmoe.errors import PrefMoEError
from prefmoe.experiments.pipeline import REFERENCE_METHODS, PipelineConfig
from prefmoe.experiments.spec import READOUT_FIELDS, holds_several_rewards
from prefmoe.experiments.sweep import FAILURES, MISSING, RESULTS, load_records
from prefmoe.models.registry import is_markovian

if TYPE_CHECKING:
    from prefmoe.experiments.spec import Cell

DOMAINS = (LOCOMOTION, ANTMAZE, METAWORLD)
DOMAIN_NAMES = {LOCOMOTION: "D4RL Locomotion", ANTMAZE: "AntMaze", METAWORLD: "MetaWorld"}
DOMAIN_METRICS = {LOCOMOTION: "normalized score", ANTMAZE: "normalized score", METAWORLD: "success rate, %"}
# Settings that never name a column: they identify the cell. Anything else that varies (the thread count or the
# device too: results depend on them) becomes part of the column's name.
NOT_COLUMNS = {"task", "seed", "model", "dataset", "labels"}
ID_FIELDS = ("task", "model", "seed")
"""The settings a cell id names (`task--model--sN--hash`): every other setting that varies labels the cell."""
SHORT_NAMES = {"experts": "K", "flip_rate": "flip", "subsample": "N", "annotators": "crowd", "balance_coef": "lambda"}
"""A setting's short name in column labels."""
# Fields that belong to one model's architecture: ignored when matching PrefMoE with a baseline.
MODEL_FIELDS = {"experts", "balance_coef"}
PLOTTED_FIELDS = ("experts", "flip_rate", "subsample")
"""The ablated settings whose trend the report plots and states."""
PREFMOE = "prefmoe"
PROPOSED = (PREFMOE, "prefmoe-router-likelihood-sharp", "prefmoe-annotator")
"""The models whose paired differences a report gives, in order: PrefMoE against every baseline; the routed
likelihood mixture (the router issue's variant) against those, PrefMoE and its control without routing
(`prefmoe-uniform-likelihood`); then the annotator-aware model against all of them (`statistics.paired_comparisons`)."""
MODEL_ORDER = ("mr", "pt", "rime", "mr-ensemble", "prefmmt", "prefmmt-wide", "prefmoe-uniform", PREFMOE,
               "prefmoe-uniform-likelihood", "prefmoe-router-likelihood-sharp", "prefmoe-annotator",
               *REFERENCE_METHODS)


def model_rank(model: str) -> int:
    """The model's place in MODEL_ORDER; a model this list does not know sits with PrefMoE, before the references."""
    return MODEL_ORDER.index(model) if model in MODEL_ORDER else MODEL_ORDER.index(PREFMOE)


def is_reference(column: str) -> bool:
    """Whether a column is a reference method (oracle, zero, BC) rather than a reward model."""
    return column.split(" ")[0] in REFERENCE_METHODS


def meaningless(setting: str, model: str) -> bool:
    """Whether `setting` means nothing for `model`'s cells, so their column label leaves it out: PrefMoE's
    architecture fields for a reference method, the relabel readout for a reference method or a Markovian model,
    the relabeling reward for a model that holds one (the sweep resets them, `spec.make_cell`)."""
    reference = model in REFERENCE_METHODS
    if setting in MODEL_FIELDS:
        return reference
    if setting == "relabel_reward":
        return not holds_several_rewards(model)
    return setting in READOUT_FIELDS and (reference or is_markovian(model))


def fmt_value(v: Any) -> str:
    """A setting's value in a column label."""
    return "default" if v is None else (f"{v:g}" if isinstance(v, float) else str(v))


def setting_words(model: str, settings: Sequence[tuple[str, Any]], stage: str | None = None) -> list[str]:
    """`settings` as `short=value` words (`K=2`, `crowd=100`, `readout=default`), less the settings that mean nothing
    for `model`, and, for a cell that stops at the reward model (`stage`, else the settings' own, is `reward`), how
    it would relabel (`PipelineConfig.relabel_fields`, which its id leaves out too): how a report's column and
    `prefmoe bench --list` both name what sets a cell apart."""
    stage = stage or dict(settings).get("stage")
    unused = set(PipelineConfig.relabel_fields) if stage == "reward" else set()
    return [f"{SHORT_NAMES.get(k, k)}={fmt_value(v)}" for k, v in settings
            if not meaningless(k, model) and k not in unused]


def column_label(model: str, settings: Sequence[tuple[str, Any]], stage: str | None = None) -> str:
    """`model` and its `settings`' words: a report's column (`prefmoe K=2 readout=window`)."""
    return " ".join([model, *setting_words(model, settings, stage)])


def varying_settings(configs: Sequence[dict[str, Any]], fixed: Collection[str]) -> list[str]:
    """The fields, sorted, whose value is not the same in every one of `configs`, less `fixed` (a field a config
    leaves out counts as None)."""
    keys = {k for c in configs for k in c} - set(fixed)
    return sorted(k for k in keys if len({json.dumps(c.get(k), sort_keys=True) for c in configs}) > 1)


def cell_labels(cells: list[Cell]) -> dict[str, str]:
    """cell id -> the words of the settings besides task, model and seed (which the id names) that vary across
    `cells`: what tells two cells of one task, model and seed apart in `--list` (`K=2`, `readout=window`), in the
    words of the report's columns."""
    configs = {c.cell_id: c.config.to_dict() for c in cells}
    varying = varying_settings(list(configs.values()), ID_FIELDS)
    labels = {}
    for cid, config in configs.items():
        filled = with_later_fields(config, varying)
        words = setting_words(filled["model"], [(k, filled.get(k)) for k in varying], filled.get("stage"))
        labels[cid] = " ".join(words)
    return labels


def with_later_fields(config: dict[str, Any], fields: Collection[str]) -> dict[str, Any]:
    """`config` with each of `fields` that is a later field it leaves out at the value it held before the field
    existed (`readout` absent: `last`; `PipelineConfig.later_fields`), not at "default"."""
    return {**{k: v for k, v in PipelineConfig.later_fields.items() if k in fields}, **config}


@dataclass
class Row:
    """One cell of the sweep, flattened."""

    cell_id: str
    status: str
    """`done`, `failed` or `missing`."""
    config: dict[str, Any]
    column: str = ""
    context: tuple[tuple[str, Any], ...] = ()
    """The column's non-model settings (matched in paired comparisons)."""
    score: float | None = None
    reward: dict[str, Any] = field(default_factory=dict)
    reason: str = ""
    evaluation: dict[str, Any] = field(default_factory=dict)
    """The policy's final evaluation (score, ci95, episodes); empty at stage `reward`."""
    dataset: dict[str, Any] = field(default_factory=dict)
    """The behaviour data's summary (success_rate or normalized_score_mean, sizes)."""
    relabel: dict[str, Any] = field(default_factory=dict)
    """The relabeled rewards' fidelity against the true ones (Spearman per step, segment, episode return)."""

    @property
    def reason_line(self) -> str:
        """The reason's first line without the folders searched on the machine that ran it (reports travel)."""
        line = self.reason.splitlines()[0] if self.reason else ""
        return re.sub(r" \(looked for [^)]*\)", "", line)

    @property
    def task(self) -> str:
        return self.config["task"]

    @property
    def model(self) -> str:
        return self.config["model"]

    @property
    def seed(self) -> int:
        return self.config["seed"]

    @property
    def domain(self) -> str:
        return get_task(self.task).domain


@dataclass
class SweepData:
    """Every row of a sweep folder and what varies across them."""

    root: Path
    rows: list[Row]
    varying: list[str]
    stage: str
    """`all` when any finished cell has a policy score, else `reward`."""
    spec: dict[str, Any]

    @property
    def metric_name(self) -> str:
        return "policy score" if self.stage == "all" else "task-reward accuracy of the reward model (%)"

    def columns(self) -> list[str]:
        """Method columns in a fixed model order (`MODEL_ORDER`: baselines, PrefMoE, then the models this project
        added), then oracle, zero and BC."""
        keys = {r.column: (model_rank(r.model), json.dumps(r.context, default=str), r.column) for r in self.rows}
        return sorted(keys, key=keys.__getitem__)

    def tasks(self) -> list[str]:
        order = {t: i for i, t in enumerate(dict.fromkeys(r.task for r in self.rows))}
        return sorted(order, key=lambda t: (DOMAINS.index(get_task(t).domain), order[t]))


RewardKey = tuple[str, tuple[tuple[str, Any], ...], str]
"""(task, the varying settings that decide the reward model as (field, value) pairs, model)."""


def reward_models(data: SweepData) -> dict[RewardKey, dict[int, Row]]:
    """The finished rows with reward metrics, one per reward model: by (task, reward settings, model), then by
    seed. Cells that differ only after the reward model (`PipelineConfig.post_reward_fields`: the readout, the
    relabeling reward, the stage) train one and the same, so it counts once, not once per cell."""
    groups: dict[RewardKey, dict[int, Row]] = defaultdict(dict)
    for row in data.rows:
        if row.status == "done" and row.reward:
            setting = tuple((k, row.config.get(k)) for k in data.varying
                            if k not in PipelineConfig.post_reward_fields)
            groups[(row.task, setting, row.model)].setdefault(row.seed, row)
    return groups


def by_reward_model(data: SweepData) -> list[tuple[str, str, list[Row]]]:
    """(task, reward model's label, its finished rows, one per seed) in task and model order. Cells that differ only
    after the reward model (the readout, the relabeling reward) train one and the same (`reward_models`),
    so it is listed once, under its model and reward settings (`prefmoe`, not once per readout column)."""
    task_order = {t: i for i, t in enumerate(data.tasks())}
    keyed = [((task_order[task], model_rank(model), json.dumps(setting, default=str)),
              task, column_label(model, setting), [seeds[s] for s in sorted(seeds)])
             for (task, setting, model), seeds in reward_models(data).items()]
    return [(task, label, rows) for _, task, label, rows in sorted(keyed, key=lambda k: k[0])]


def load_sweep(root: str | Path) -> SweepData:
    """Read results, failures and missing records of a sweep folder."""
    root = Path(root)
    if not (root / RESULTS).is_dir() and not (root / MISSING).is_dir() and not (root / FAILURES).is_dir():
        raise PrefMoEError(f"{root}: not a sweep folder (no results/, failures/ or missing/; run `prefmoe bench`)")
    spec_path = root / "spec.json"
    spec = read_json(spec_path) if spec_path.exists() else {}
    done = load_records(root, RESULTS)
    done_ids = {r["cell_id"] for r in done}
    others = [r for r in load_records(root, FAILURES) + load_records(root, MISSING) if r["cell_id"] not in done_ids]
    records = done + others
    if not records:
        raise PrefMoEError(f"{root}: the sweep folder holds no records yet")
    # every record's keys: a later field at its default is left out of the configs that predate it or keep it
    varying = varying_settings([r["config"] for r in records], NOT_COLUMNS)
    rows = []
    for rec in records:
        cfg = with_later_fields(rec["config"], varying)
        context = tuple((k, cfg.get(k)) for k in varying)
        row = Row(cell_id=rec["cell_id"], status=rec.get("status", "done"), config=cfg,
                  column=column_label(cfg["model"], context, cfg.get("stage")),
                  context=tuple((k, v) for k, v in context if k not in MODEL_FIELDS),
                  reason=rec.get("reason") or rec.get("error") or "")
        result = rec.get("result") or {}
        row.reward = result.get("reward") or {}
        row.evaluation = result.get("eval") or {}
        row.dataset = result.get("dataset") or {}
        row.relabel = result.get("relabel") or {}
        if result.get("eval") and result["eval"].get("score") is not None:
            row.score = float(result["eval"]["score"])
        rows.append(row)
    stage = "all" if any(r.score is not None for r in rows) else "reward"
    if stage == "reward":
        for row in rows:
            gt = row.reward.get("gt_accuracy")
            row.score = None if gt is None else 100.0 * float(gt)
    return SweepData(root=root, rows=rows, varying=varying, stage=stage, spec=spec)
