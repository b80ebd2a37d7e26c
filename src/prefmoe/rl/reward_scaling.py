"""Reward normalizations applied before IQL, as CORL's IQL and Preference Transformer's code do them.

- `corl` (CORL `modify_reward`): locomotion and MetaWorld (the task's `reward_transform` is `locomotion_scale`)
  r * horizon / (max - min episode return); AntMaze (`minus_one`) r - 1.
- `pt` (Preference Transformer's IQL code): the same, plus a shift of +0.5 per step on hopper, walker2d and
  halfcheetah after the scaling.
- `none`: rewards as they are.

Why the shift matters (survival bias): on tasks whose episodes terminate (hopper, walker2d) a positive constant
per step makes every extra step of staying alive worth 0.5 / (1 - discount) in the limit, whatever the reward
model says, so a policy can score well by merely not falling; a learned reward that is poor on its own content
then looks better than it is. On halfcheetah (never terminates; timeouts are not terminals here) a constant shift
moves all values alike and does not change the policy. `r - 1` on AntMaze is the opposite: every step costs, so
reaching the goal (which terminates) early pays. Learned rewards compared across models should use the same
scaling, and results on terminating tasks under `pt` should say so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from prefmoe.data.dataset import OfflineDataset
from prefmoe.envs.tasks import LOCOMOTION, TaskSpec
from prefmoe.errors import PrefMoEError

SCALINGS = ("corl", "pt", "none")
PT_SHIFT = 0.5


@dataclass(frozen=True)
class RewardScaling:
    """r' = scale * r + shift, fitted on a dataset; stored in the run's config for provenance."""

    name: str
    scale: float = 1.0
    shift: float = 0.0

    def apply(self, rewards: np.ndarray) -> np.ndarray:
        return (np.asarray(rewards, dtype=np.float64) * self.scale + self.shift).astype(np.float32)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "scale": self.scale, "shift": self.shift}


def fit_reward_scaling(name: str, dataset: OfflineDataset, task: TaskSpec) -> RewardScaling:
    """The scaling `name` (`corl`, `pt`, `none`) for `task`, with the return range taken from `dataset`."""
    if name not in SCALINGS:
        raise PrefMoEError(f"unknown reward scaling {name!r} (choose from {', '.join(SCALINGS)})")
    if name == "none":
        return RewardScaling("none")
    transform = task.iql.reward_transform
    if transform == "minus_one":
        return RewardScaling(name, 1.0, -1.0)
    if transform != "locomotion_scale":
        raise PrefMoEError(f"task {task.name}: unknown reward_transform {transform!r}")
    shift = PT_SHIFT if name == "pt" and task.domain == LOCOMOTION else 0.0
    if not dataset.rewards.any():  # the `zero` control: every scale of 0 is 0, so no return range is needed
        return RewardScaling(name, 1.0, shift)
    returns = dataset.episode_returns()
    spread = float(returns.max() - returns.min())
    if spread <= 0.0:
        raise PrefMoEError(
            f"{dataset.source}: every episode has the same return {float(returns[0]):.4g}; "
            "the return-range scaling is undefined (use --reward-scaling none)"
        )
    return RewardScaling(name, task.horizon / spread, shift)
