"""The low-level controller of the AntMaze data: an ant that walks to a target x-y, trained with SAC.

As in D4RL (and Minari's reproduction of it) the controller learns in open space, not in a maze: gymnasium's Ant-v5
(the model the maze uses, without the walls), a target drawn in a disk of radius `target_radius` around the ant
(D4RL's disk sampler: radius R * U, angle uniform), a new target once the torso is within GOAL_RADIUS of it.

- observation (29): the D4RL maze observation without the torso x-y (27) and the target relative to the torso (2),
  by default in the torso's heading frame (rotated by minus its yaw: "ahead" is always the first coordinate, so the
  policy need not learn the rotation from the quaternion); `target_frame="world"` keeps world axes. The absolute
  x-y is left out, as D4RL's controller left it out: it would tie the policy to the place it learned in.
- reward: progress_weight * (distance to the target before - after) / dt + healthy_reward (while healthy)
  - ctrl_cost_weight * |a|^2. The target is fixed within a step and the distance is continuous, so the progress
  term telescopes and cannot be farmed by walking back and forth. With Ant-v5's weights (progress 1, control 0.5)
  walking barely pays: a gait needs large actions (|a|^2 of 2-4, an estimate), whose cost of 1-2 per step eats the
  progress of about 1 m/s, and a 300k-step SAC run learned to stand still with small actions (0.04 m/s towards its
  targets; mean |a|^2 0.9 in its maze data, the 0.2 action noise included). The defaults weigh progress 2 and
  control 0.1, so walking at 1 m/s earns about 2.7 per step against 1 for standing.
- the episode ends when the ant is unhealthy (torso z outside [0.2, 1.0], Ant-v5's rule) and, with
  `end_when_flipped`, when it lies on its back, which Ant-v5's rule counts as healthy: a flipped ant is useless.

In the maze, `WaypointController` gives it the BFS waypoint of `Maze.waypoint` (the next cell's centre, or the goal
in the goal's own cell) as its target, D4RL's navigation policy.

The cpu preset's run (these defaults, 460k steps, one core, about 5.5 min per 20k-step chunk) closed on its targets
at 0.01-0.17 m/s up to 200k steps, 0.30 at 220k, 0.46 at 280k and 0.6-0.9 from 300k on (3 probe episodes per
snapshot, `benchmarks/antmaze_controller_check.py`), but it still ends up on its back in most 1000-step maze
episodes; the play data restarts such an ant (`AntMazeBuildConfig.restart_after_flip`), and `end_when_flipped`
is the training-side remedy, not yet the default.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC

from prefmoe.config_base import ConfigDict
from prefmoe.data.sac_snapshots import SACTrainConfig, TrainingRun, chunk_seed, evaluate, make_sac, train_sac
from prefmoe.envs.antmaze import GOAL_RADIUS, Maze
from prefmoe.errors import PrefMoEError

TARGET_FRAMES = ("body", "world")
_ADDED_FIELDS = {"end_when_flipped": False}  # ControllerTask fields added later -> the value earlier runs had
_SELECTION_STREAM = 3  # the chunk_seed stream of the snapshot-selection episodes (training uses 0 and 1)


def torso_yaw(obs: np.ndarray) -> float:
    """The torso's heading (rad) from the maze observation's quaternion qpos[3:7] (w, x, y, z; MuJoCo's order)."""
    w, x, y, z = (float(v) for v in obs[3:7])
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def torso_up(obs: np.ndarray) -> float:
    """The vertical component of the torso's up axis (1 upright, below 0 upside down), from qpos[3:7]."""
    _, x, y, _ = (float(v) for v in obs[3:7])
    return 1.0 - 2.0 * (x * x + y * y)


def controller_obs(obs: np.ndarray, target: np.ndarray, frame: str = "body") -> np.ndarray:
    """(29,) the controller's input: the 29-d maze observation without x-y, then the target relative to the torso,
    in the torso's heading frame (`body`) or in world axes (`world`)."""
    rel = np.asarray(target, dtype=np.float64) - obs[:2]
    if frame == "body":
        yaw = torso_yaw(obs)
        c, s = np.cos(yaw), np.sin(yaw)
        rel = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
    return np.concatenate([obs[2:], rel])


@dataclass(frozen=True)
class ControllerTask(ConfigDict):
    """The controller's training environment and reward (part of the dataset recipe)."""

    target_radius: float = 10.0
    """Targets are drawn within this distance (m) of the ant (D4RL: 10)."""
    episode_steps: int = 500
    """Steps per training episode (time limit)."""
    progress_weight: float = 2.0
    """Weight of the progress term (m/s towards the target)."""
    healthy_reward: float = 1.0
    """Reward per step while the torso height is in [0.2, 1.0] (Ant-v5)."""
    ctrl_cost_weight: float = 0.1
    """Weight of the squared-action cost (Ant-v5: 0.5, under which standing still beats walking)."""
    target_frame: str = "body"
    """The target's frame in the observation: `body` (the torso's heading) or `world` (D4RL's)."""
    end_when_flipped: bool = False
    """Also end the episode when the torso is upside down (`torso_up` < 0). Ant-v5's height rule counts an ant on
    its back as healthy (the torso rests at about 0.25 m), so without this a flip costs only the progress it
    forgoes; the 320k-step cpu run flipped in most 1000-step maze episodes."""

    choices: ClassVar[dict[str, Any]] = {"target_frame": TARGET_FRAMES}

    def validate(self) -> None:
        self.require(self.target_radius > GOAL_RADIUS, "target_radius", f"above the goal radius {GOAL_RADIUS}")
        self.require(self.episode_steps >= 1, "episode_steps", "at least 1")
        for name in ("progress_weight", "healthy_reward", "ctrl_cost_weight"):
            self.require(getattr(self, name) >= 0, name, "at least 0")

    def make_env(self) -> gym.Env:
        return TimeLimit(TargetReachAnt(self), max_episode_steps=self.episode_steps)

    def run_name(self) -> str:
        """Names the training run in its work folder (the environment and its reward). Fields added after runs
        were made are left out while they hold the value those runs had, so the runs keep their folders."""
        fields = {k: v for k, v in asdict(self).items() if _ADDED_FIELDS.get(k, object()) != v}
        return "TargetReachAnt-v5 " + json.dumps(fields, sort_keys=True)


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

    @property
    def dt(self) -> float:
        """Seconds per step (Ant-v5's frame skip times its timestep)."""
        return float(self._ant.dt)

    def _draw_target(self, xy: np.ndarray) -> np.ndarray:
        angle = 2 * np.pi * self.np_random.uniform()
        radius = self.task.target_radius * self.np_random.uniform()
        return xy[:2] + radius * np.array([np.cos(angle), np.sin(angle)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, _ = self._ant.reset(seed=int(self.np_random.integers(2**31 - 1)))
        self._target = self._draw_target(obs[:2])
        return controller_obs(obs, self._target, self.task.target_frame), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        before = float(np.linalg.norm(self._target - self._ant.data.qpos[:2]))
        obs, _, unhealthy, _, _ = self._ant.step(action)  # Ant-v5's forward reward is unused
        unhealthy = unhealthy or (self.task.end_when_flipped and torso_up(obs) < 0.0)
        after = float(np.linalg.norm(self._target - obs[:2]))
        t = self.task
        reward = (t.progress_weight * (before - after) / self.dt + t.healthy_reward * (not unhealthy)
                  - t.ctrl_cost_weight * float(np.square(action).sum()))
        reached = after <= GOAL_RADIUS
        if reached:
            self._target = self._draw_target(obs[:2])
        return (controller_obs(obs, self._target, self.task.target_frame), reward, bool(unhealthy), False,
                {"reached": reached})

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
    """D4RL's navigation policy: the SAC controller walking to the maze's BFS waypoint towards a goal.

    With `target_distance` the controller is shown the waypoint's direction at that distance, as D4RL's data
    script did (10 m, "in-distribution" for a controller trained on targets up to 10 m away): it walks at the pace
    it learned for far targets instead of slowing for a waypoint that is never more than a cell or so away. The
    builds leave it off: with the cpu run's 340k-step snapshot it made navigation worse here (0 of 24 probe
    episodes reached the evaluation goal with it, 4 of 24 without; benchmarks/antmaze_controller_check.py).
    """

    def __init__(self, model: SAC, maze: Maze, target_frame: str = "body", target_distance: float | None = None
                 ) -> None:
        self.model = model
        self.maze = maze
        self.target_frame = target_frame
        self.target_distance = target_distance

    @classmethod
    def from_run(cls, run: TrainingRun, task: ControllerTask, maze: Maze, seed: int, episodes: int = 0,
                 target_distance: float | None = None) -> tuple[WaypointController, int, list[float]]:
        """The best snapshot of `run`, its chunk index and the returns it was chosen by.

        With `episodes` 0 the returns are the run's own evaluations (SAC's, a few episodes each); otherwise every
        snapshot is evaluated afresh on `episodes` deterministic episodes of the training task (the same episodes
        for each), since the run's few-episode returns are dominated by whether the ant happened to fall.
        """
        if not run.evals:
            raise PrefMoEError(f"{run.work_dir}: the controller run has no snapshot yet")
        env = task.make_env()
        model = make_sac(env, run.config, seed)
        if episodes:
            returns = []
            for chunk in range(len(run.evals)):
                model.policy.actor.load_state_dict(run.snapshot_actor(chunk))
                returns.append(evaluate(model, env, episodes, chunk_seed(seed, 0, stream=_SELECTION_STREAM)))
        else:
            returns = [r for _, r in run.evals]
        best = int(np.argmax(returns))
        model.policy.actor.load_state_dict(run.snapshot_actor(best))
        env.close()
        return cls(model, maze, task.target_frame, target_distance), best, returns

    def act(self, obs: np.ndarray, goal: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(action (8,), waypoint (2,)) for the maze observation `obs` (29,) and the commanded goal x-y."""
        waypoint = self.maze.waypoint(obs[:2], goal)
        target = waypoint
        if self.target_distance is not None:
            rel = waypoint - obs[:2]
            norm = float(np.linalg.norm(rel))
            if norm > 0:
                target = obs[:2] + rel * (self.target_distance / norm)
        action, _ = self.model.predict(controller_obs(obs, target, self.target_frame), deterministic=deterministic)
        return np.asarray(action, dtype=np.float64), waypoint
