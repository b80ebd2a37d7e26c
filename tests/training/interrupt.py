"""A trainer hook that stops a run after a given epoch as Ctrl-C would, for the resume tests."""

from __future__ import annotations

from prefmoe.training.trainer import Trainer, TrainerHook


class Interrupt(TrainerHook):
    def __init__(self, after_epoch: int) -> None:
        self.after_epoch = after_epoch

    def on_epoch_end(self, trainer: Trainer, epoch: int, metrics: dict[str, float]) -> None:
        if epoch == self.after_epoch:
            raise KeyboardInterrupt
