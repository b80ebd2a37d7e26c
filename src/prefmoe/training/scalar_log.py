"""Where a run's scalars go besides its metrics.csv: TensorBoard and Weights & Biases, both optional packages.

A run asks `open_scalar_writer(folder, tensorboard, wandb)` for one writer with TensorBoard's interface
(`add_scalar(tag, value, step)`, `flush()`, `close()`); reward training, policy training and the pipeline all log
through it. TensorBoard writes `folder/tensorboard`. A W&B run is opened once per command (`open_wandb`) and shared
by the runs of that command, each under its own tag prefix (`reward/`, `policy/`, `seed1/`): the steps of a W&B run
must not go back, so every flush is one `log` call whose x-axis is a `<prefix>step` entry, not W&B's own step.
Neither package is a dependency: asking for one that is not installed is a one-line PrefMoEError.
"""

from __future__ import annotations

import importlib
import os
from collections import defaultdict
from pathlib import Path
from typing import Any, Protocol

from prefmoe.errors import PrefMoEError


class ScalarWriter(Protocol):
    def add_scalar(self, tag: str, value: float, step: int) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


class WandbRun:
    """A W&B run (from `wandb.init`) and the tag prefix its writers put before every tag."""

    def __init__(self, run: Any, prefix: str = "") -> None:
        self.run, self.prefix = run, prefix

    def scoped(self, prefix: str) -> WandbRun:
        """The same W&B run, its tags under `prefix` (a stage or a seed of the command)."""
        return WandbRun(self.run, self.prefix + prefix)

    def finish(self) -> None:
        self.run.finish()


class _WandbWriter:
    """ScalarWriter onto a W&B run: a step's scalars are buffered and logged together at flush."""

    def __init__(self, wandb: WandbRun) -> None:
        self.wandb = wandb
        self.pending: dict[int, dict[str, float]] = defaultdict(dict)

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.pending[int(step)][self.wandb.prefix + tag] = float(value)

    def flush(self) -> None:
        for step in sorted(self.pending):
            self.wandb.run.log({**self.pending[step], f"{self.wandb.prefix}step": step})
        self.pending.clear()

    def close(self) -> None:
        self.flush()


class _Writers:
    """One ScalarWriter that writes to several."""

    def __init__(self, writers: list[Any]) -> None:
        self.writers = writers

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        for w in self.writers:
            w.add_scalar(tag, value, step)

    def flush(self) -> None:
        for w in self.writers:
            w.flush()

    def close(self) -> None:
        for w in self.writers:
            w.close()


def open_scalar_writer(folder: str | os.PathLike[str], tensorboard: bool = False, wandb: WandbRun | None = None
                       ) -> ScalarWriter | None:
    """A writer to TensorBoard (`folder/tensorboard`) and/or the W&B run; None when neither is asked for."""
    writers: list[Any] = []
    if tensorboard:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise PrefMoEError("TensorBoard logging needs the tensorboard package (pip install prefmoe[tensorboard])"
                               ) from None
        writers.append(SummaryWriter(log_dir=str(Path(folder) / "tensorboard")))
    if wandb is not None:
        writers.append(_WandbWriter(wandb))
    return _Writers(writers) if writers else None


def open_wandb(project: str, name: str, config: dict[str, Any], folder: str | os.PathLike[str]) -> WandbRun:
    """A new W&B run named `name` in `project`, its config `config`, its local files under `folder`."""
    try:
        wandb = importlib.import_module("wandb")
    except ImportError:
        raise PrefMoEError("Weights & Biases logging (--wandb) needs the wandb package (pip install wandb)") from None
    Path(folder).mkdir(parents=True, exist_ok=True)
    return WandbRun(wandb.init(project=project, name=name, config=config, dir=str(folder)))
