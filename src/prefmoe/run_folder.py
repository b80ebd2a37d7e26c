"""A run folder: the config.json that says which run it holds, and the metrics.csv the run appends to.

Reward-model runs (prefmoe.training.run_dir), policy runs (prefmoe.rl.policy_run) and pipeline cells
(prefmoe.experiments.pipeline) keep their runs this way; each adds its own checkpoints and results.

- A rerun into an existing folder resumes it only if its config describes the same run: `check_same_run` compares
  the entries that identify the run (`identity`), nested configs field by field, and skips the dotted names in
  `ignore` (the device or thread count may change between sessions).
- One rule for configs written by earlier versions: a setting that a stored config.json lacks was added after the
  run started, and the run used the value that the setting's default (`defaults`) names.
- metrics.csv is appended row by row (not rewritten per log); a resumed run first cuts it back to the rows its
  checkpoint has seen (`truncate_metrics`), which also drops a row cut short by a kill.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any, ClassVar

from prefmoe.atomic import read_json, write_json, write_text
from prefmoe.errors import PrefMoEError

CONFIG = "config.json"
METRICS = "metrics.csv"


def setting_diff(stored: dict[str, Any], now: dict[str, Any], defaults: dict[str, Any] | None = None,
                 identity: Sequence[str] | None = None, ignore: Collection[str] = (), ignore_keys: Collection[str] = (),
                 only_now: bool = False, prefix: str = "") -> dict[str, tuple[Any, Any]]:
    """{name: (stored value, value now)} for each setting that differs between `stored` and `now`, nested dicts field
    by field (named `key.field`).

    Judged: the `identity` keys (default: every key of either side; with `only_now`, only the keys `now` has, at every
    level), none whose dotted name is in `ignore` or whose key is in `ignore_keys` (at any depth). A setting that one
    side lacks counts as its value in `defaults` (nested alike): a config written before the setting existed, or one
    that leaves a setting at its default out (ConfigDict.later_fields), means the default.

    Two readings, one rule: a resume (`setting_changes`) has the config class's defaults for a field either side
    lacks; a sweep record held against what the presets give now (`only_now`: `experiments.sweep.changed_settings`)
    has no such class, so a field only the record has (since removed, or a later field left out at its default) is
    no evidence that the record is another run. Names are unique in the result: a duplicated `identity` key, or a
    top-level key `a.b` beside a nested `a` with field `b`, gives one entry (the last)."""
    defaults = defaults or {}
    diff: dict[str, tuple[Any, Any]] = {}
    if identity is not None:
        keys = list(identity)
    else:
        keys = [*now, *(() if only_now else (k for k in stored if k not in now))]
    for key in keys:
        name = prefix + key
        if name in ignore or key in ignore_keys:
            continue
        was, new = stored.get(key, defaults.get(key)), now.get(key, defaults.get(key))
        if isinstance(new, dict) and (isinstance(was, dict) or only_now):
            inner = list(new) if only_now else sorted(set(was) | set(new))
            diff.update(setting_diff(was if isinstance(was, dict) else {}, new, defaults.get(key), inner, ignore,
                                     ignore_keys, only_now, f"{name}."))
        elif was != new:
            diff[name] = (was, new)
    return diff


def setting_changes(stored: dict[str, Any], now: dict[str, Any], defaults: dict[str, Any] | None = None,
                    identity: Sequence[str] | None = None, ignore: Collection[str] = ()) -> list[str]:
    """`name was -> now` for each setting that differs (`setting_diff`, both sides judged): what a resume reports."""
    return [f"{name} {_short(was)} -> {_short(new)}"
            for name, (was, new) in setting_diff(stored, now, defaults, identity, ignore).items()]


class RunFolder:
    """The folder of one run: its config.json and metrics.csv. A kind of run names what identifies it."""

    identity: ClassVar[tuple[str, ...] | None] = None
    """The config.json entries that must match for a rerun to resume the run (None: every entry)."""
    ignore: ClassVar[frozenset[str]] = frozenset()
    """Dotted names of settings that may change between the sessions of one run (`config.device`)."""
    metrics_key: ClassVar[str] = "step"
    """The metrics.csv column that orders the rows (what `truncate_metrics` cuts at)."""

    def defaults(self) -> dict[str, Any]:
        """The value of each setting (nested like config.json) for a config written before the setting existed."""
        return {}

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    @property
    def config_path(self) -> Path:
        return self.path / CONFIG

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS

    # ----------------------------------------------------------------- config
    def read_config(self) -> dict[str, Any]:
        if not self.config_path.exists():
            raise PrefMoEError(f"{self.config_path}: not found (is {self.path} a run folder?)")
        try:
            return read_json(self.config_path)
        except PrefMoEError as exc:
            raise PrefMoEError(f"{exc}; it says which run the folder holds: restore it, or use another --out"
                               ) from None

    def write_config(self, config: dict[str, Any]) -> None:
        write_json(self.config_path, config)

    def check_same_run(self, config: dict[str, Any]) -> None:
        """Raise unless the stored config.json describes the same run as `config` (see `setting_changes`)."""
        changes = setting_changes(self.read_config(), config, self.defaults(), self.identity, self.ignore)
        if changes:
            raise PrefMoEError(f"{self.path}: holds a run with other settings ({', '.join(changes)}); use another "
                               "--out")

    def claim(self, config: dict[str, Any]) -> None:
        """Write `config` as the folder's config.json, or check that the run already there is the same run."""
        if self.config_path.exists():
            self.check_same_run(config)
        else:
            self.write_config(config)

    # ----------------------------------------------------------------- metrics
    def append_metrics(self, row: dict[str, Any], columns: Sequence[str] | None = None) -> None:
        """Append one row; a new file gets the header `columns` (default: the row's keys), and a row fills only the
        header's columns (missing ones stay empty).

        An append, not an atomic rewrite, so a long run does not rewrite the file at every log; a row cut short by
        a kill is dropped by `truncate_metrics` when the run resumes.
        """
        new = not self.metrics_path.exists() or self.metrics_path.stat().st_size == 0
        self.path.mkdir(parents=True, exist_ok=True)
        header = list(columns or row) if new else self._header()
        with self.metrics_path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=header, extrasaction="ignore", restval="", lineterminator="\n")
            if new:
                writer.writeheader()
            writer.writerow(row)

    def metrics_rows(self) -> list[dict[str, str]]:
        """The complete rows of metrics.csv, as text (a row cut short by a kill is left out)."""
        if not self.metrics_path.exists():
            return []
        with self.metrics_path.open(newline="") as fh:
            return [row for row in csv.DictReader(fh) if None not in row and None not in row.values()]

    def truncate_metrics(self, last: float) -> None:
        """Keep the complete rows whose `metrics_key` is at most `last` (those a resumed checkpoint has seen),
        atomically."""
        if not self.metrics_path.exists():
            return
        header = self._header()
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
        writer.writeheader()
        writer.writerows(row for row in self.metrics_rows() if _number(row.get(self.metrics_key)) <= last)
        write_text(self.metrics_path, buf.getvalue())

    def _header(self) -> list[str]:
        with self.metrics_path.open(newline="") as fh:
            return next(csv.reader(fh), [])


def _number(text: str | None) -> float:
    try:
        return float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return float("inf")


def _short(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, default=str)
    return text if len(text) <= 80 else text[:77] + "..."
