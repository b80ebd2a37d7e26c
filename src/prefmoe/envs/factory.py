"""Environment factories: one gymnasium environment per task, seeded."""

from __future__ import annotations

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

        # without gymnasium's passive checker: it only warns, at every creation and first reset, that MetaWorld's
        # declared observation space has dimensions with equal bounds and that observations leave it (a property
        # of the third-party env, nothing to act on; the checker changes no step)
        return gym.make("Meta-World/MT1", env_name=task.env_id, seed=seed, disable_env_checker=True, **kwargs)
    if task.domain == ANTMAZE:
        from gymnasium.wrappers import TimeLimit

        from prefmoe.envs.antmaze import D4RLAntMaze, maze_of_task

        # D4RL's evaluation task (start (1, 1), fixed goal cell, 29-d observation); see envs/antmaze.py
        return TimeLimit(D4RLAntMaze(maze_of_task(task.name), **kwargs), max_episode_steps=task.horizon)
    raise PrefMoEError(f"task {task.name}: no environment factory for domain {task.domain!r}")
