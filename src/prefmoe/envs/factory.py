"""Environment factories: one gymnasium environment per task, seeded."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym

from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD, TaskSpec
from prefmoe.errors import PrefMoEError


def make_env(task: TaskSpec, seed: int | None = None, **kwargs: Any) -> gym.Env:
    """A fresh environment for `task`. `seed` seeds MetaWorld's task sampling; reset(seed=...) seeds episodes."""
    if task.domain == LOCOMOTION:
        return gym.make(task.env_id, **kwargs)
    if task.domain == METAWORLD:
        import metaworld  # noqa: F401  (registers Meta-World/*)

        with warnings.catch_warnings():  # MetaWorld's observation space has dimensions with equal bounds, and
            # gymnasium's passive checker says so at every creation: a property of the env, nothing to act on
            warnings.filterwarnings("ignore", message=".*A Box observation space maximum and minimum values are "
                                    "equal", category=UserWarning)
            return gym.make("Meta-World/MT1", env_name=task.env_id, seed=seed, **kwargs)
    if task.domain == ANTMAZE:
        from gymnasium.wrappers import TimeLimit

        from prefmoe.envs.antmaze import D4RLAntMaze, maze_of_task

        # D4RL's evaluation task (start (1, 1), fixed goal cell, 29-d observation); see envs/antmaze.py
        return TimeLimit(D4RLAntMaze(maze_of_task(task.name), **kwargs), max_episode_steps=task.horizon)
    raise PrefMoEError(f"task {task.name}: no environment factory for domain {task.domain!r}")
