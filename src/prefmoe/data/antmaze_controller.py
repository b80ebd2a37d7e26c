"""The low-level controller of the AntMaze data: an ant that walks to a target x-y, trained with SAC.

As in D4RL (and Minari's reproduction of it) the controller learns in open space, not in a maze: gymnasium's Ant-v5
(the model the maze uses, without the walls), a target drawn in a disk of radius `target_radius` around the ant
(D4RL's disk sampler: radius R * U, angle uniform), a new target once the torso is within GOAL_RADIUS of it.

- observation (29): the D4RL maze observation without the torso x-y (27) and the target relative to the torso (2).
  The absolute x-y is left out, as D4RL's controller left it out: it would tie the policy to the place it learned in.
- reward: progress_weight * (distance to the target before - after) / dt + healthy_reward (while healthy)
  - ctrl_cost_weight * |a|^2. The target is fixed within a step and the distance is continuous, so the progress
  term telescopes and cannot be farmed by walking back and forth. Ant-v5's weights by default.
- the episode ends when the ant is unhealthy (torso z outside [0.2, 1.0], Ant-v5's rule): a flipped ant is useless.

In the maze, `WaypointController` gives it the BFS waypoint of `Maze.waypoint` (the next cell's centre, or the goal
in the goal's own cell) as its target, D4RL's navigation policy.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC

from prefmoe.data.sac_snapshots import SACTrainConfig, TrainingRun, make_sac, train_sac
from prefmoe.envs.antmaze import GOAL_RADIUS, Maze
from prefmoe.errors import PrefMoEError


def controller_obs(obs: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(29,) the controller's input: the 29-d maze observation without x-y, then the target relative to the torso."""
    return np.concatenate([obs[2:], np.asarray(target, dtype=np.float64) - obs[:2]])


@dataclass(frozen=True)
class ControllerTask:
    """The controller's training environment and reward (part of the dataset recipe)."""

    target_radius: float = 10.0
    """Targets are drawn within this distance (m) of the ant (D4RL: 10)."""
    episode_steps: int = 500
    """Steps per training episode (time limit)."""
    progress_weight: float = 1.0
    """Weight of the progress term (m/s towards the target)."""
    healthy_reward: float = 1.0
    """Reward per step while the torso height is in [0.2, 1.0] (Ant-v5)."""
    ctrl_cost_weight: float = 0.5
    """Weight of the squared-action cost (Ant-v5)."""

    def __post_init__(self) -> None:
        if self.target_radius <= GOAL_RADIUS:
            raise PrefMoEError(f"target_radius must exceed the goal radius {GOAL_RADIUS}, got {self.target_radius}")
        if self.episode_steps < 1:
            raise PrefMoEError(f"episode_steps must be at least 1, got {self.episode_steps}")
        if min(self.progress_weight, self.healthy_reward, self.ctrl_cost_weight) < 0:
            raise PrefMoEError("the controller's reward weights must be >= 0")

    def make_env(self) -> gym.Env:
        return TimeLimit(TargetReachAnt(self), max_episode_steps=self.episode_steps)

    def run_name(self) -> str:
        """Names the training run in its work folder (the environment and its reward)."""
        return "TargetReachAnt-v5 " + json.dumps(asdict(self), sort_keys=True)


class TargetReachAnt(gym.Env):
    """Gymnasium's Ant-v5 in open space rewarded for walking to a target x-y; see the module docstring."""

    def __init__(self, task: ControllerTask) -> None:
        from gymnasium.envs.mujoco.ant_v5 import AntEnv

        self.task = task
        # reset noise 0.1 on qpos and qvel, as the maze env and D4RL's ant
        self._ant = AntEnv(exclude_current_positions_from_observation=False, include_cfrc_ext_in_observation=False,
                           reset_noise_scale=0.1)
        self.action_space = self._ant.action_space
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(29,), dtype=np.float64)
        self._target = np.zeros(2)

    def _draw_target(self, xy: np.ndarray) -> np.ndarray:
        angle = 2 * np.pi * self.np_random.uniform()
        radius = self.task.target_radius * self.np_random.uniform()
        return xy[:2] + radius * np.array([np.cos(angle), np.sin(angle)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, _ = self._ant.reset(seed=int(self.np_random.integers(2**31 - 1)))
        self._target = self._draw_target(obs[:2])
        return controller_obs(obs, self._target), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        before = float(np.linalg.norm(self._target - self._ant.data.qpos[:2]))
        obs, _, unhealthy, _, _ = self._ant.step(action)  # Ant-v5's forward reward is unused
        after = float(np.linalg.norm(self._target - obs[:2]))
        t = self.task
        reward = (t.progress_weight * (before - after) / self._ant.dt + t.healthy_reward * (not unhealthy)
                  - t.ctrl_cost_weight * float(np.square(action).sum()))
        reached = after <= GOAL_RADIUS
        if reached:
            self._target = self._draw_target(obs[:2])
        return controller_obs(obs, self._target), reward, bool(unhealthy), False, {"reached": reached}

    def close(self) -> None:
        self._ant.close()


def controller_work_dir(root: Path, task: ControllerTask, train: SACTrainConfig, seed: int) -> Path:
    """The training work folder under `root`, keyed by the controller's task, SAC config and seed (maze-free)."""
    return Path(root) / f"antmaze-controller-{train.train_id(task.run_name(), seed)}-seed{seed}.work"


def train_controller(task: ControllerTask, train: SACTrainConfig, seed: int, work_dir: Path, resume: bool = True,
                     on_chunk: Any = None, progress: bool = True) -> TrainingRun:
    """Train (or resume) the controller with SB3 SAC in checkpointed chunks (see sac_snapshots)."""
    return train_sac(None, train, seed, work_dir, resume=resume, on_chunk=on_chunk, progress=progress,
                     env_fn=task.make_env, run_name=task.run_name(), info_keys=())


class WaypointController:
    """D4RL's navigation policy: the SAC controller walking to the maze's BFS waypoint towards a goal."""

    def __init__(self, model: SAC, maze: Maze) -> None:
        self.model = model
        self.maze = maze

    @classmethod
    def from_run(cls, run: TrainingRun, task: ControllerTask, maze: Maze, seed: int
                 ) -> tuple[WaypointController, int]:
        """The best-evaluated snapshot of `run` (SAC's return oscillates) and its chunk index."""
        if not run.evals:
            raise PrefMoEError(f"{run.work_dir}: the controller run has no snapshot yet")
        chunk = int(np.argmax([r for _, r in run.evals]))
        env = task.make_env()
        model = make_sac(env, run.config, seed)
        model.policy.actor.load_state_dict(run.snapshot_actor(chunk))
        env.close()
        return cls(model, maze), chunk

    def act(self, obs: np.ndarray, goal: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(action (8,), waypoint (2,)) for the maze observation `obs` (29,) and the commanded goal x-y."""
        waypoint = self.maze.waypoint(obs[:2], goal)
        action, _ = self.model.predict(controller_obs(obs, waypoint), deterministic=deterministic)
        return np.asarray(action, dtype=np.float64), waypoint
