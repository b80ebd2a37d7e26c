"""The self-describing run directory of one reward-model training run (a prefmoe.run_folder.RunFolder).

    RUN/config.json                      resolved configuration (model, ModelConfig, TrainConfig, data, seed, ...)
    RUN/metrics.csv                      one row per epoch, namespaced columns (`train/loss`, `val/accuracy`, ...)
    RUN/checkpoints/last.{safetensors,json}   everything needed to resume (model, optimizer, RNG, counters)
    RUN/checkpoints/best.{safetensors,json}   the model with the lowest validation loss so far
    RUN/summary.json                     written once training has finished
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from prefmoe.atomic import read_json, write_json
from prefmoe.checkpoint import checkpoint_exists, load_checkpoint, save_checkpoint
from prefmoe.errors import PrefMoEError
from prefmoe.models.config import ModelConfig
from prefmoe.run_folder import RunFolder
from prefmoe.training.config import TrainConfig

# Entries of config.json that must match for a rerun to resume a run (device and thread count may differ).
IDENTITY_KEYS = ("model", "model_config", "train_config", "label_filter_config", "dataset_fingerprint",
                 "pool_fingerprint", "seed")


class RunDir(RunFolder):
    identity = IDENTITY_KEYS
    metrics_key = "epoch"
    summary_path = property(lambda self: self.path / "summary.json")
    last_path = property(lambda self: self.path / "checkpoints" / "last")
    best_path = property(lambda self: self.path / "checkpoints" / "best")

    def defaults(self) -> dict[str, Any]:
        return {"model_config": dataclasses.asdict(ModelConfig()), "train_config": dataclasses.asdict(TrainConfig())}

    # ----------------------------------------------------------------- metrics
    def read_metrics(self) -> list[dict[str, float]]:
        """Complete rows of metrics.csv as floats (empty cells become NaN)."""
        rows = []
        for raw in self.metrics_rows():
            try:
                rows.append({k: float(v) if v != "" else float("nan") for k, v in raw.items()})
            except ValueError:
                continue
        return rows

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

    def checkpoint_path(self, which: str) -> Path:
        """The `best` or `last` checkpoint's path (without its suffixes); another name raises PrefMoEError."""
        paths = {"best": self.best_path, "last": self.last_path}
        if which not in paths:
            raise PrefMoEError(f"unknown checkpoint {which!r} (best or last)")
        return paths[which]

    def resume_point(self) -> str:
        """Where rerunning this run's training starts: its last checkpoint's epoch, in words."""
        if self.is_finished():
            return "the finished run (nothing left to train)"
        if not self.has_last():
            return f"the start (no checkpoint in {self.path} yet)"
        meta = self._last_meta()
        epochs = self.read_config().get("train_config", {}).get("epochs")
        return f"epoch {meta.get('epoch')} of {epochs} (its last checkpoint, {self.last_path})"

    def trained_seconds(self) -> float:
        """Seconds of training up to the last checkpoint, over every session of the run (0 without a checkpoint or
        for one that predates the clock): what a resumed run has already cost."""
        return float(self._last_meta().get("wall_s", 0.0)) if self.has_last() else 0.0

    def _last_meta(self) -> dict[str, Any]:
        """The meta entries of the last checkpoint (epoch, step, wall_s), without loading its tensors."""
        return read_json(self.last_path.with_name(self.last_path.name + ".json")).get("meta", {})

    # ----------------------------------------------------------------- summary
    def is_finished(self) -> bool:
        return self.summary_path.exists()

    def write_summary(self, summary: dict[str, Any]) -> None:
        write_json(self.summary_path, summary)

    def read_summary(self) -> dict[str, Any]:
        if not self.summary_path.exists():
            raise PrefMoEError(f"{self.summary_path}: not found (is {self.path} a finished reward-model run?)")
        return read_json(self.summary_path)
