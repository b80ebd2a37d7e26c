"""build_model and model_names: every model module of this package registers itself on import."""

from __future__ import annotations

import importlib
import pkgutil

import prefmoe.models as _package
from prefmoe.errors import unknown_name
from prefmoe.models.base import MODELS, RewardModel
from prefmoe.models.config import ModelConfig


def _import_model_modules() -> None:
    # Importing each module runs its @register_model decorators; a new model file needs no edit here.
    for info in pkgutil.iter_modules(_package.__path__):
        importlib.import_module(f"{_package.__name__}.{info.name}")


def model_names() -> list[str]:
    _import_model_modules()
    return sorted(MODELS)


def check_model(name: str) -> None:
    """Raise PrefMoEError, naming the closest registered reward model, unless `name` is one."""
    names = model_names()
    if name not in names:
        raise unknown_name("reward model", name, names)


def base_model(name: str) -> str | None:
    """The registered name of the nearest registered class that `name`'s class derives from (`prefmoe` for a
    router variant or prefmoe-uniform); None for a model no registered model is the base of."""
    check_model(name)
    by_class = {cls: registered for registered, cls in MODELS.items() if registered != name}
    return next((by_class[cls] for cls in MODELS[name].__mro__[1:] if cls in by_class), None)


def build_model(name: str, config: ModelConfig, obs_dim: int, act_dim: int) -> RewardModel:
    """The registered model `name` for observations of obs_dim and actions of act_dim; unknown names raise."""
    check_model(name)
    return MODELS[name](config, obs_dim, act_dim)


def default_readout(name: str) -> str:
    """The relabel readout the registered model `name` is read with where a run names none: its class's
    `default_readout`; `last` for a Markovian model, which has no readout (its relabel reads each transition)."""
    check_model(name)
    return "last" if MODELS[name].markovian else MODELS[name].default_readout


def default_readouts() -> dict[str, str]:
    """{name: default_readout} of every registered sequence model (a Markovian model has no readout)."""
    return {name: MODELS[name].default_readout for name in model_names() if not MODELS[name].markovian}


def default_reward(name: str) -> str | None:
    """The reward the registered model `name` relabels with where a run names none (its class's
    `default_reward`); None for a model that holds a single reward."""
    check_model(name)
    return MODELS[name].default_reward


def reward_name_problem(name: str, reward: str, experts: int | None = None) -> str | None:
    """Why the registered model `name` (with `experts` experts, where known) cannot relabel with a reward called
    `reward`, or None when it can (its class's `reward_name_problem`)."""
    check_model(name)
    return MODELS[name].reward_name_problem(reward, experts)


def is_markovian(name: str) -> bool:
    """Whether the registered model `name` scores each transition on its own (relabeled per transition, so a
    readout or relabel stride means nothing for it): its class's `markovian`."""
    check_model(name)
    return MODELS[name].markovian
