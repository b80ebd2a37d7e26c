"""The --tensorboard and --wandb flags of the training commands (prefmoe.training.scalar_log does the logging)."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from prefmoe.training.scalar_log import WandbRun


def add_logging_arguments(p: argparse.ArgumentParser, tensorboard_help: str) -> None:
    p.add_argument("--tensorboard", action="store_true", help=f"{tensorboard_help} (needs the tensorboard package)")
    p.add_argument("--wandb", action="store_true",
                   help="also log to Weights & Biases (needs the wandb package; a rerun that resumes is a new W&B run)")
    p.add_argument("--wandb-project", default="prefmoe", metavar="NAME", help="the W&B project (default prefmoe)")


@contextlib.contextmanager
def wandb_run(args: argparse.Namespace, out: str | Path, config: dict[str, Any]) -> Iterator[WandbRun | None]:
    """The W&B run of this command when --wandb was given (named after OUT, files under OUT), finished at the end."""
    if not args.wandb:
        yield None
        return
    from prefmoe.training.scalar_log import open_wandb

    run = open_wandb(args.wandb_project, Path(out).name, config, out)
    try:
        yield run
    finally:
        run.finish()
