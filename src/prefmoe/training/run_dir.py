"""The self-describing run directory of one reward-model training run.

    RUN/config.json                      resolved configuration (model, ModelConfig, TrainConfig, data, seed, ...)
    RUN/metrics.csv                      one row per epoch, namespaced columns (`train/loss`, `val/accuracy`, ...)
    RUN/checkpoints/last.{safetensors,json}   everything needed to resume (model, optimizer, RNG, counters)
    RUN/checkpoints/best.{safetensors,json}   the model with the lowest validation loss so far
    RUN/summary.json                     written once training has finished
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

from prefmoe.atomic import write_json, write_text
from prefmoe.checkpoint import checkpoint_exists, load_checkpoint, save_checkpoint
from prefmoe.errors import PrefMoEError
from prefmoe.models.config import ModelConfig
from prefmoe.training.config import TrainConfig

# Entries of config.json that must match for a rerun to resume a run (device and thread count may differ).
IDENTITY_KEYS = ("model", "model_config", "train_config", "label_filter_config", "dataset_fingerprint",
                 "pool_fingerprint", "seed")
# A field added to a config after a run was started is absent from its config.json; the run used the behaviour that
# the field's default now names, so an absent field counts as its default when a resumed run is checked.
_FIELD_DEFAULTS: dict[str, dict[str, Any]] = {"model_config": ModelConfig().to_dict(),
                                              "train_config": TrainConfig().to_dict()}


class RunDir:
    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    config_path = property(lambda self: self.path / "config.json")
    metrics_path = property(lambda self: self.path / "metrics.csv")
    summary_path = property(lambda self: self.path / "summary.json")
    last_path = property(lambda self: self.path / "checkpoints" / "last")
    best_path = property(lambda self: self.path / "checkpoints" / "best")

    # ----------------------------------------------------------------- config
    def read_config(self) -> dict[str, Any]:
        return self._read_json(self.config_path)

    def write_config(self, config: dict[str, Any]) -> None:
        write_json(self.config_path, config)

    def check_same_run(self, config: dict[str, Any]) -> None:
        """Raise unless an existing config.json describes the same run as `config` (so resuming is sound)."""
        old = self.read_config()
        for key in IDENTITY_KEYS:
            was, now = old.get(key), config.get(key)
            if was == now:
                continue
            if isinstance(was, dict) and isinstance(now, dict):
                defaults = _FIELD_DEFAULTS.get(key, {})
                was = {**{k: v for k, v in defaults.items() if k in now}, **was}
                diff = sorted(k for k in set(was) | set(now) if was.get(k) != now.get(k))
                if not diff:
                    continue
                what = ", ".join(f"{key}.{k} {_short(was.get(k))} -> {_short(now.get(k))}" for k in diff)
            else:
                what = f"{key} {_short(was)} -> {_short(now)}"
            raise PrefMoEError(f"{self.config_path}: this run was started with other settings ({what}); "
                               f"use a new --out folder")

    # ----------------------------------------------------------------- metrics
    def append_metrics(self, row: dict[str, Any]) -> None:
        """Append one epoch's row (the header comes from the first row).

        An append, not an atomic rewrite, so a 10,000-epoch run does not rewrite the file every epoch; a row
        cut short by a kill is dropped by `truncate_metrics` when the run resumes.
        """
        new = not self.metrics_path.exists() or self.metrics_path.stat().st_size == 0
        self.path.mkdir(parents=True, exist_ok=True)
        fieldnames = list(row) if new else self._header()
        with self.metrics_path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=fieldnames, extrasaction="ignore", restval="")
            if new:
                writer.writeheader()
            writer.writerow(row)

    def read_metrics(self) -> list[dict[str, float]]:
        """Complete rows of metrics.csv as floats (empty cells become NaN)."""
        if not self.metrics_path.exists():
            return []
        rows = []
        with self.metrics_path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            for raw in reader:
                if None in raw or any(v is None for v in raw.values()):
                    continue  # a row cut short
                try:
                    rows.append({k: float(v) if v != "" else float("nan") for k, v in raw.items()})
                except ValueError:
                    continue
        return rows

    def truncate_metrics(self, last_epoch: int) -> None:
        """Keep the rows of epochs <= last_epoch (those the resumed checkpoint has seen), atomically."""
        if not self.metrics_path.exists():
            return
        header = self._header()
        rows = [r for r in self.read_metrics() if r.get("epoch", float("inf")) <= last_epoch]
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=header, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: _fmt(v) for k, v in r.items()})
        write_text(self.metrics_path, buf.getvalue())

    def _header(self) -> list[str]:
        with self.metrics_path.open(newline="") as fh:
            return next(csv.reader(fh), [])

    # ----------------------------------------------------------------- checkpoints
    def has_last(self) -> bool:
        return checkpoint_exists(self.last_path)

    def has_best(self) -> bool:
        return checkpoint_exists(self.best_path)

    def save_last(self, state: dict[str, Any], meta: dict[str, Any]) -> None:
        save_checkpoint(self.last_path, state, meta)

    def save_best(self, state: dict[str, Any], meta: dict[str, Any]) -> None:
        save_checkpoint(self.best_path, state, meta)

    def load_last(self) -> tuple[Any, dict[str, Any]]:
        return load_checkpoint(self.last_path)

    def load_best(self) -> tuple[Any, dict[str, Any]]:
        return load_checkpoint(self.best_path)

    def resume_point(self) -> str:
        """Where rerunning this run's training starts: its last checkpoint's epoch, in words."""
        if self.is_finished():
            return "the finished run (nothing left to train)"
        if not self.has_last():
            return f"the start (no checkpoint in {self.path} yet)"
        meta = self._read_json(self.last_path.with_name(self.last_path.name + ".json")).get("meta", {})
        epochs = self.read_config().get("train_config", {}).get("epochs")
        return f"epoch {meta.get('epoch')} of {epochs} (its last checkpoint, {self.last_path})"

    # ----------------------------------------------------------------- summary
    def is_finished(self) -> bool:
        return self.summary_path.exists()

    def write_summary(self, summary: dict[str, Any]) -> None:
        write_json(self.summary_path, summary)

    def read_summary(self) -> dict[str, Any]:
        return self._read_json(self.summary_path)

    @staticmethod
    def _read_json(path: Path) -> dict[str, Any]:
        if not path.exists():
            raise PrefMoEError(f"{path}: not found (is {path.parent} a reward-model run directory?)")
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise PrefMoEError(f"{path}: unreadable JSON ({str(exc).splitlines()[0][:100]})") from None
        if not isinstance(doc, dict):
            raise PrefMoEError(f"{path}: expected a JSON object")
        return doc


def _fmt(value: float) -> str:
    if value != value:  # NaN
        return ""
    return str(int(value)) if float(value).is_integer() and abs(value) < 2**53 else repr(value)


def _short(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, default=str)
    return text if len(text) <= 80 else text[:77] + "..."
