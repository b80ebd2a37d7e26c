"""The interface the run loop trains through, and the registry of algorithms by name."""

from __future__ import annotations

from typing import Any, Protocol

import torch

from prefmoe.errors import PrefMoEError
from prefmoe.rl.bc import BehaviourCloning
from prefmoe.rl.config import ALGOS, IQLConfig
from prefmoe.rl.iql import IQL
from prefmoe.rl.networks import GaussianActor
from prefmoe.rl.replay import Batch


class OfflineAlgorithm(Protocol):
    name: str
    metric_names: tuple[str, ...]
    """Names of the entries of the tensor `update` returns (namespaced as CleanRL does)."""
    actor: GaussianActor

    def update(self, batch: Batch, step: int) -> torch.Tensor: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


ALGORITHMS: dict[str, type] = dict(zip(ALGOS, (IQL, BehaviourCloning), strict=True))


def make_algorithm(config: IQLConfig, obs_dim: int, act_dim: int, generator: torch.Generator,
                   device: torch.device) -> OfflineAlgorithm:
    if config.algo not in ALGORITHMS:
        raise PrefMoEError(f"unknown algorithm {config.algo!r} (choose from {', '.join(ALGORITHMS)})")
    return ALGORITHMS[config.algo](obs_dim, act_dim, config, generator, device)
