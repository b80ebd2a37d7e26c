"""Experiment specs: a small JSON file that names a grid of pipeline cells, resolved into PipelineConfigs.

A spec holds `defaults` (PipelineConfig fields shared by every cell), `grids` (each a dict of fields whose list
values are crossed; a scalar is one value) and `seeds` (crossed with every grid). The packaged specs (`table1`,
`experts`, `noise`, `annotators`) live in `experiments/specs/`; any path to a JSON file of the same form works.
Overrides given at run time (preset, stage, tasks, seeds, threads, `--set` fields) are applied before the cell
id is computed, so a cell id is a pure function of the resolved config, thread count included.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from prefmoe.atomic import JSON_ERRORS, json_problem, read_text
from prefmoe.envs.tasks import get_task
from prefmoe.errors import InvalidField, PrefMoEError
from prefmoe.experiments.pipeline import REFERENCE_METHODS, PipelineConfig
from prefmoe.models.registry import default_reward, is_markovian, model_names

SPEC_KEYS = ("name", "description", "defaults", "grids", "seeds", "vary", "notes")
READOUT_FIELDS = ("readout", "relabel_stride")
"""How a sequence model's window scores become per-step rewards: meaningless for a model that reads no window."""
REQUIRED_FIELDS = ("task", "model")  # every cell names them: a spec without them is not a default run
_FIELDS = {f.name: f for f in dataclasses.fields(PipelineConfig)}


@dataclass(frozen=True)
class Cell:
    """One resolved run of a sweep."""

    cell_id: str
    """`<task>--<model>--s<seed>--<hash>`: readable, and unique per resolved config."""
    config: PipelineConfig


@dataclass(frozen=True)
class Spec:
    """A parsed spec file."""

    name: str
    description: str
    defaults: dict[str, Any]
    grids: tuple[dict[str, Any], ...]
    seeds: tuple[int, ...]
    vary: str | None = None
    """The ablated field the report plots on its x axis (`experts`, `flip_rate`, `subsample`), or None."""
    source: str = ""
    """Where the spec was read from."""

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "defaults": self.defaults,
                "grids": list(self.grids), "seeds": list(self.seeds), "vary": self.vary, "source": self.source}


def spec_names() -> list[str]:
    """The packaged specs."""
    folder = resources.files("prefmoe.experiments") / "specs"
    return sorted(p.name.removesuffix(".json") for p in folder.iterdir() if p.name.endswith(".json"))


def load_spec(name_or_path: str | Path) -> Spec:
    """A packaged spec by name, or a spec JSON file by path."""
    text = str(name_or_path)
    if text in spec_names():
        source = f"prefmoe:specs/{text}.json"
        raw = (resources.files("prefmoe.experiments") / "specs" / f"{text}.json").read_text()
    else:
        path = Path(text)
        if not path.is_file():
            raise PrefMoEError(f"{text}: neither a spec name ({', '.join(spec_names())}) nor a spec file")
        source, raw = str(path), read_text(path, "a spec JSON file")
    try:
        data = json.loads(raw)
    except JSON_ERRORS as exc:
        raise PrefMoEError(f"{source}: not valid JSON ({json_problem(exc)})") from None
    return parse_spec(data, source)


def parse_spec(data: Any, source: str = "<spec>") -> Spec:
    """Check a spec's structure and field names; values are checked when cells are resolved."""
    if not isinstance(data, dict):
        raise PrefMoEError(f"{source}: a spec is a JSON object")
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise PrefMoEError(f"{source}: unknown spec key(s) {', '.join(unknown)} (allowed: {', '.join(SPEC_KEYS)})")
    defaults = data.get("defaults", {})
    grids = data.get("grids", [{}])
    seeds = data.get("seeds", [0])
    if not isinstance(defaults, dict) or not isinstance(grids, list) or not all(isinstance(g, dict) for g in grids):
        raise PrefMoEError(f"{source}: `defaults` must be an object and `grids` a list of objects")
    if not grids:
        raise PrefMoEError(f"{source}: `grids` is empty")
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) for s in seeds):
        raise PrefMoEError(f"{source}: `seeds` must be a non-empty list of integers")
    for where, block in [("defaults", defaults)] + [(f"grids[{i}]", g) for i, g in enumerate(grids)]:
        bad = sorted(set(block) - set(_FIELDS))
        if bad:
            raise PrefMoEError(f"{source}: {where} has unknown field(s) {', '.join(bad)} "
                               f"(PipelineConfig fields: {', '.join(_FIELDS)})")
        if "seed" in block:
            raise PrefMoEError(f"{source}: {where} sets `seed`; list seeds in the spec's `seeds`")
    vary = data.get("vary")
    if vary is not None and (not isinstance(vary, str) or vary not in _FIELDS):
        raise PrefMoEError(f"{source}: `vary` {vary!r} is not a PipelineConfig field")
    return Spec(name=str(data.get("name") or Path(source).stem), description=str(data.get("description", "")),
                defaults=dict(defaults), grids=tuple(dict(g) for g in grids), seeds=tuple(seeds), vary=vary,
                source=source)


def parse_assignment(text: str) -> tuple[str, Any]:
    """`field=value` from `--set`: the value is read as JSON where it parses (numbers, null), else as a string (also
    where json refuses it for its size or depth: the config's type check then names what the field takes)."""
    if "=" not in text:
        raise PrefMoEError(f"--set {text!r}: expected FIELD=VALUE")
    key, value = text.split("=", 1)
    key = key.strip().replace("-", "_")
    if key not in _FIELDS or key == "seed":
        raise PrefMoEError(f"--set {text!r}: {key!r} is not a settable PipelineConfig field")
    try:
        return key, json.loads(value)
    except JSON_ERRORS:  # JSONDecodeError is a ValueError
        return key, value


def resolve_cells(spec: Spec, overrides: dict[str, Any] | None = None, tasks: list[str] | None = None,
                  seeds: list[int] | None = None, models: list[str] | None = None) -> list[Cell]:
    """Every cell of the spec, in spec order, after overrides; `tasks`/`seeds`/`models` keep only those.

    At stage `reward` the oracle, zero and BC cells are left out: they train no reward model.
    """
    overrides = dict(overrides or {})
    if tasks is not None:
        tasks = [get_task(t).name for t in tasks]
    cells: list[Cell] = []
    seen: set[str] = set()
    for i, grid in enumerate(spec.grids):
        merged = {**spec.defaults, **grid}
        axes = {k: (v if isinstance(v, list) else [v]) for k, v in merged.items()}
        for key in overrides:
            axes[key] = [overrides[key]]
        missing = [k for k in REQUIRED_FIELDS if k not in axes]
        names = list(axes)
        for combo in itertools.product(*(axes[n] for n in names)):
            values = dict(zip(names, combo, strict=True))
            for seed in seeds if seeds is not None else spec.seeds:
                cell = make_cell({**values, "seed": seed}, spec.source, overrides)
                if missing:  # after make_cell, which names a wrong value first
                    raise PrefMoEError(f"{spec.source}: grids[{i}] gives its cells no {' and no '.join(missing)}; "
                                       "set them in the spec's `defaults` or in the grid")
                if tasks is not None and cell.config.task not in tasks:
                    continue
                if models is not None and cell.config.model not in models:
                    continue
                if cell.config.stage == "reward" and cell.config.model in REFERENCE_METHODS:
                    continue  # oracle, zero and BC have no reward model: nothing to measure at that stage
                if cell.cell_id not in seen:
                    seen.add(cell.cell_id)
                    cells.append(cell)
    return cells


def holds_several_rewards(model: str) -> bool:
    """Whether the cells of `model` can name a `relabel_reward` (a registered model with a `default_reward`; not
    a reference method)."""
    return model not in REFERENCE_METHODS and model in model_names() and default_reward(model) is not None


def make_cell(values: dict[str, Any], source: str = "<spec>", overrides: Iterable[str] = ()) -> Cell:
    """The cell of one set of PipelineConfig values (checked: unknown task, model, preset or stage raise; an error
    names `source`, or `--set FIELD` where FIELD is one of the `overrides`)."""
    if values.get("relabel_reward") is not None and not holds_several_rewards(str(values.get("model"))):
        values = {**values, "relabel_reward": None}  # (`--set relabel_reward=...` names the models that hold several)
    try:
        config = PipelineConfig.from_dict(values)
    except InvalidField as exc:  # a value of the wrong type, or one its field refuses
        where = f"--set {exc.field}" if exc.field in overrides else source
        raise PrefMoEError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise PrefMoEError(f"{source}: {exc}") from None
    task = config.task_spec()
    config = dataclasses.replace(config, task=task.name)  # aliases resolve to one id
    if config.model in REFERENCE_METHODS or is_markovian(config.model):
        # no window readout: the readout and stride settings are left at their defaults, so a sweep run with
        # `--set readout=window` shares MR's and the references' cells with sweeps that never set it
        config = dataclasses.replace(config, **{k: PipelineConfig.later_fields[k] for k in READOUT_FIELDS})
    return Cell(cell_id=cell_id(config), config=config)


def cell_id(config: PipelineConfig) -> str:
    """Readable prefix plus a hash of every field (thread count included): equal ids mean equal runs."""
    return f"{config.task}--{config.model}--s{config.seed}--{digest(config.to_dict())}"


def cell_parts(cell_id: str) -> tuple[str, str, int] | None:
    """(task, model, seed) read back from a `cell_id`; None for a string not of that shape."""
    parts = cell_id.split("--")
    if len(parts) != 4 or not parts[2].startswith("s") or not parts[2][1:].isdigit():
        return None
    return parts[0], parts[1], int(parts[2][1:])


def reward_id(config: PipelineConfig) -> str:
    """The id of the cell's pool and reward model: a hash of every field but the post-reward ones (readout, relabel
    stride, relabeling reward, policy steps, stage), so cells that differ only in those share one reward model."""
    return f"{config.task}--{config.model}--s{config.seed}--{digest(config.reward_config())}"


def digest(values: dict[str, Any]) -> str:
    """A 10-hex-digit hash of JSON-able `values` (key order does not matter): cell ids, reward ids, stale tags."""
    blob = json.dumps(values, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:10]
