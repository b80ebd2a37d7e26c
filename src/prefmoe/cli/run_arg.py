"""The RUN argument of the commands that read a run: the folder of the kind they need, or one line saying why not.

A `prefmoe run` folder stands for the reward-model or policy run it holds (said on stderr); a folder of another
kind is refused with what it is and the command that reads it (prefmoe.experiments.run_kind).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from prefmoe.experiments.run_kind import Want


def reward_run(path: str) -> str:
    """The reward-model run that RUN names."""
    return _run(path, "reward")


def policy_run(path: str) -> str:
    """The policy run that RUN names."""
    return _run(path, "policy")


def _run(path: str, want: Want) -> str:
    from prefmoe.experiments.run_kind import run_for

    run = run_for(path, want)
    if run != Path(path):
        print(f"{path}: a `prefmoe run` folder; using its {want} run {run}", file=sys.stderr)
    return str(run)
