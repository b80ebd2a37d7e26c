"""AntMaze 'play' datasets in the D4RL manner: a SAC walking controller steered by a BFS planner.

Stage 1, the controller (antmaze_controller.py): SB3 SAC trained to walk to a target x-y in open space, in
checkpointed chunks (sac_snapshots); the snapshot of best mean return on `selection_episodes` fresh episodes drives
the data. One run serves both mazes.

Stage 2, the play data: plays of `episode_steps` steps in the task's maze (envs/antmaze.py). Each play starts
in a random free cell that is not a goal cell (D4RL's play files are `multistart_True`) and commands a goal drawn
from the maze's hand-picked goal cells (D4RL's BIG_MAZE / HARDEST_MAZE `g` cells), jittered by +-goal_noise m;
when the ant reaches it (within 0.5 m) another goal cell is commanded (`new_goal_on_reach`; D4RL's own script kept
one goal per episode). The controller's stochastic action gets Gaussian noise of std `action_noise` (D4RL's
`--noisy`: 0.2), clipped to [-1, 1]. An ant that has lain on its back for `restart_after_flip` steps ends its
episode (a timeout) and the play goes on from another random cell with another goal, so a play holds one episode or
more. Plays are collected in checkpointed chunks; every play draws its randomness from (seed, play index) alone,
so chunking and resuming never change the arrays.

What is stored, following D4RL's antmaze files:
- observations / next_observations: the 29-d observation (qpos[:15], qvel[:14]); the goal is not in it;
- infos/goal: the commanded goal x-y in effect at each step (D4RL's `infos/goal`);
- rewards: D4RL relabels its files (relabel_antmaze_rewards.py) with the sparse reward of the *evaluation* goal,
  not the commanded one: r_t = 1 when the next x-y is within 0.5 of the evaluation goal (here the centre of the
  goal cell, (6, 6) medium / (7, 9) large), else 0; infos/success holds the same indicator;
- terminals: D4RL sets them equal to that reward while the trajectory runs on, and so does this builder
  (`goal_terminals`): IQL and the other learners stop bootstrapping at the goal, so its value is the reward there
  rather than one more step of walking on. The episode is not split there (OfflineDataset ends an episode at a
  terminal only when the trajectory does not run on); every episode ends with a timeout (at the play's end or at
  a flip restart);
- infos/goal_reached (the commanded goal was reached at this step) and infos/waypoint (the controller's target).
D4RL also stored infos/qpos and infos/qvel; here they equal the observation, so they are left out.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from tqdm.auto import tqdm

from prefmoe import __version__
from prefmoe.checkpoint import checkpoint_exists, load_checkpoint, save_checkpoint
from prefmoe.config_base import ConfigDict
from prefmoe.data.antmaze_controller import (
    ControllerTask,
    WaypointController,
    controller_work_dir,
    torso_up,
    train_controller,
)
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.sac_snapshots import SACTrainConfig
from prefmoe.envs.antmaze import GOAL_RADIUS, D4RLAntMaze, Maze, maze_of_task
from prefmoe.envs.tasks import ANTMAZE, TaskSpec, get_task
from prefmoe.errors import PrefMoEError

_PLAY_STREAM = 7  # the SeedSequence stream of the play episodes (seed, stream, episode)


def _default_train() -> SACTrainConfig:
    return SACTrainConfig(total_steps=460_000, random_steps=10_000, eval_every=20_000, eval_episodes=2)


@dataclass(frozen=True)
class AntMazeBuildConfig(ConfigDict):
    """How an AntMaze play dataset is built (the seed is separate: it is not part of the recipe)."""

    controller: ControllerTask = field(default_factory=ControllerTask)
    """The controller's training environment and reward."""
    train: SACTrainConfig = field(default_factory=_default_train)
    """The controller's SAC run (environment steps, chunking, network)."""
    transitions: int = 200_000
    """Transitions of play data; a multiple of `episode_steps`."""
    episode_steps: int = 1000
    """Steps per play episode (D4RL: 1000, the evaluation horizon)."""
    action_noise: float = 0.2
    """Std of the Gaussian noise added to the controller's action (D4RL: 0.2)."""
    goal_noise: float = 1.0
    """Half-width (m) of the uniform jitter of a commanded goal around its cell's centre (cells are 4 m)."""
    new_goal_on_reach: bool = True
    """Command another goal cell when the goal is reached (False: keep it for the episode, D4RL's script)."""
    restart_after_flip: int | None = 20
    """Once the ant has lain on its back for this many steps, end the episode (a timeout: it cannot walk on,
    whatever it does) and go on from a new random cell with a new goal, as D4RL's script reset on `done`; the
    1000 steps of a play are then split between episodes. The steps on its back stay in the data so that the
    upside-down states are observations too: a learner bootstraps from the last one's successor, and with none of
    them among the observations its value there is an unconstrained guess (IQL's Q diverged within 40k updates on
    data that restarted at the first such step). None: the ant lies there until the play's end (D4RL's data)."""
    goal_terminals: bool = True
    """Set `terminals` on every step that earns the sparse reward, as D4RL's AntMaze files do (the ant walks on, so
    the episode goes on too); False: no terminals at all. To a bootstrapping learner on rewards r - 1, a goal step
    without a terminal is worth one step's reward more than walking past; with one it ends the cost of time, so
    values rise from about -1/(1 - discount) far from the goal to 0 at it."""
    selection_episodes: int = 10
    """Deterministic episodes of the controller's task on which every snapshot is evaluated to pick the one that
    drives the data (0: the training run's own evaluations, `train.eval_episodes` each)."""

    def validate(self) -> None:
        self.require(self.episode_steps >= 1, "episode_steps", "at least 1")
        self.require(self.transitions >= 1, "transitions", "at least 1")
        self.require(self.transitions % self.episode_steps == 0, "transitions",
                     f"a multiple of episode_steps ({self.episode_steps})")
        self.require(self.restart_after_flip is None or self.restart_after_flip >= 1, "restart_after_flip",
                     "at least 1 (or None)")
        self.require(self.selection_episodes >= 0, "selection_episodes", "at least 0")
        self.require(self.action_noise >= 0, "action_noise", "at least 0")
        self.require(0 <= self.goal_noise < 2.0, "goal_noise", "in [0, 2) m (half a cell)")

    @property
    def episodes(self) -> int:
        return self.transitions // self.episode_steps

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["train"]["net_arch"] = list(self.train.net_arch)
        return json.loads(json.dumps(d))

    def recipe_id(self) -> str:
        """Short hash of the recipe, for cache keys: a changed recipe never reuses a stale file."""
        text = json.dumps({"builder": "antmaze", **self.to_json()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    def recipe(self, maze: Maze) -> str:
        goal_rule = "a new goal cell when one is reached" if self.new_goal_on_reach else "one goal per episode"
        flips = ("" if self.restart_after_flip is None else f", restarting from another random cell once the ant "
                 f"has lain on its back for {self.restart_after_flip} steps")
        return (
            f"{self.episodes} plays of {self.episode_steps} steps in the {maze.name} maze from a random free "
            f"non-goal cell{flips}, commanding goals drawn from the cells {list(maze.play_goal_cells)} "
            f"(+-{self.goal_noise} m), {goal_rule}; a BFS planner over the maze cells gives the next cell's "
            f"centre as waypoint to a SAC goal-reaching ant ({self.train.total_steps} steps in open space, the "
            f"snapshot of best mean return on {self.selection_episodes or self.train.eval_episodes} episodes), "
            f"stochastic actions plus Gaussian noise std {self.action_noise}; rewards: 1 within {GOAL_RADIUS} of "
            f"the evaluation goal cell {maze.goal_cell} (D4RL's relabeling)"
            f"{', terminals on the same steps' if self.goal_terminals else ', no terminals'}, infos/goal the "
            f"commanded goal"
        )


# Presets are data. paper: D4RL's 1M transitions; cpu: a fifth of it and a shorter controller run.
PRESETS: dict[str, AntMazeBuildConfig] = {
    "smoke": AntMazeBuildConfig(train=SACTrainConfig(total_steps=2_000, random_steps=1_000, eval_every=1_000,
                                                     eval_episodes=1, net_arch=(64, 64)),
                                transitions=10_000, selection_episodes=1),
    "cpu": AntMazeBuildConfig(),
    "paper": AntMazeBuildConfig(train=SACTrainConfig(total_steps=1_000_000, random_steps=10_000, eval_every=50_000,
                                                     eval_episodes=3),
                                transitions=1_000_000),
}


def preset_config(preset: str = "cpu", controller_steps: int | None = None, net_arch: tuple[int, ...] | None = None,
                  **overrides: Any) -> AntMazeBuildConfig:
    """PRESETS[preset] with overrides (AntMazeBuildConfig.from_preset: None keeps the preset's value): top-level
    fields, and the controller run's `controller_steps` (train.total_steps) and `net_arch`."""
    config = AntMazeBuildConfig.from_preset(PRESETS, preset, "AntMaze build preset", **overrides)
    return config.replace(train=config.train.replace(total_steps=controller_steps,
                                                     net_arch=None if net_arch is None else tuple(net_arch)))


def default_work_root(out: Path) -> Path:
    """Where the work folders go by default: next to the output (the controller folder is shared by both mazes)."""
    return Path(out).parent


def build_antmaze(task: str, out: str | os.PathLike[str], config: AntMazeBuildConfig | None = None, seed: int = 0,
                  work_dir: str | os.PathLike[str] | None = None, resume: bool = True, threads: int | None = 1,
                  progress: bool = True, on_chunk: Callable[[str, int], None] | None = None,
                  chunk_episodes: int = 50) -> Path:
    """Train (or reuse) the controller, collect the play data in chunks, and write it atomically at `out`.

    `work_dir` is the folder of the work folders (default: next to `out`); `on_chunk(stage, k)` runs after chunk
    k of stage `controller` or `play` is saved (tests use it to simulate a kill). The play chunks are removed once
    the file is written; the controller run is kept (other builds reuse it).
    """
    spec = _antmaze_task(task)
    maze = maze_of_task(spec.name)
    config = config or PRESETS["cpu"]
    if chunk_episodes < 1:
        raise PrefMoEError(f"chunk_episodes must be at least 1, got {chunk_episodes}")
    out = Path(out)
    root = Path(work_dir) if work_dir is not None else default_work_root(out)
    play_dir = root / f"{spec.name}-play-{config.recipe_id()}-seed{seed}.work"
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        controller_hook = (lambda k: on_chunk("controller", k)) if on_chunk is not None else None
        run = train_controller(config.controller, config.train, seed,
                               controller_work_dir(root, config.controller, config.train, seed), resume=resume,
                               on_chunk=controller_hook, progress=progress)
        controller, best, returns = WaypointController.from_run(run, config.controller, maze, seed,
                                                                config.selection_episodes)
        controller_meta = {"controller_step": run.evals[best][0], "controller_eval_return": returns[best],
                           "controller_selection_returns": returns}
        arrays, dt = _collect(spec, maze, controller, config, seed, play_dir, resume, chunk_episodes, on_chunk,
                          progress, {"recipe_id": config.recipe_id(), "seed": seed, **controller_meta})
        infos = {k[len("infos/"):]: v for k, v in arrays.items() if k.startswith("infos/")}
        dataset = OfflineDataset(
            observations=arrays["observations"], actions=arrays["actions"], rewards=arrays["rewards"],
            next_observations=arrays["next_observations"], terminals=arrays["terminals"],
            timeouts=arrays["timeouts"], infos=infos, source=f"<build {spec.name}>",
        )
        dataset.metadata.update(_metadata(spec, maze, config, seed, arrays, dt, dataset.episode_starts))
        dataset.metadata.update(controller_meta)
        dataset.metadata["controller_evals"] = [list(e) for e in run.evals]
        dataset.metadata["controller_work_dir"] = str(run.work_dir)
        path = save_hdf5(dataset, out)
        shutil.rmtree(play_dir, ignore_errors=True)
        return path
    finally:
        torch.set_num_threads(previous_threads)


def _collect(spec: TaskSpec, maze: Maze, controller: WaypointController, config: AntMazeBuildConfig, seed: int,
             play_dir: Path, resume: bool, chunk_episodes: int, on_chunk: Callable[[str, int], None] | None,
             progress: bool, chunk_meta: dict[str, Any]) -> tuple[dict[str, np.ndarray], float]:
    """All play episodes in order, each chunk of `chunk_episodes` loaded from `play_dir` or collected and saved,
    and the environment's step duration (s)."""
    if not resume:
        shutil.rmtree(play_dir, ignore_errors=True)
    play_dir.mkdir(parents=True, exist_ok=True)
    n_chunks = -(-config.episodes // chunk_episodes)
    env = D4RLAntMaze(maze, terminate_at_goal=False)
    bar = tqdm(total=config.transitions, desc=f"play {spec.name}", unit="step", disable=None if progress else True)
    parts: list[dict[str, np.ndarray]] = []
    try:
        for k in range(n_chunks):
            first, last = k * chunk_episodes, min((k + 1) * chunk_episodes, config.episodes)
            meta = {**chunk_meta, "first_episode": first, "episodes": last - first}
            path = play_dir / f"play-{k:05d}"
            if checkpoint_exists(path):
                chunk, saved = load_checkpoint(path)
                if saved != meta:
                    raise PrefMoEError(f"{play_dir}: play chunk {k} of a different build ({saved}); use --no-resume "
                                       f"or another --work-dir")
                bar.update(last * config.episode_steps - bar.n)
            else:
                episodes = []
                for i in range(first, last):
                    episodes.append(play_episode(env, controller, maze, config, seed, i))
                    bar.update(config.episode_steps)
                chunk = {key: np.concatenate([e[key] for e in episodes]) for key in episodes[0]}
                save_checkpoint(path, chunk, meta)
                if on_chunk is not None:
                    on_chunk("play", k)
            parts.append(chunk)
        dt = env.dt
    finally:
        bar.close()
        env.close()
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}, dt


def play_episode(env: D4RLAntMaze, controller: WaypointController, maze: Maze, config: AntMazeBuildConfig,
                  seed: int, episode: int) -> dict[str, np.ndarray]:
    """One play episode; its randomness (cells, goals, noise, policy sampling, reset) comes from (seed, episode)."""
    rng = np.random.default_rng([seed, _PLAY_STREAM, episode])
    goal_cells = maze.play_goal_cells
    starts = [c for c in maze.free_cells if c not in goal_cells]

    def draw_goal(exclude: Any = None) -> tuple[Any, np.ndarray]:
        cells = [c for c in goal_cells if c != exclude]
        cell = cells[int(rng.integers(len(cells)))]
        return cell, maze.cell_xy(cell) + rng.uniform(-1.0, 1.0, size=2) * config.goal_noise

    def start() -> tuple[np.ndarray, Any, np.ndarray]:
        episode_seed = int(rng.integers(2**31 - 1))
        torch.manual_seed(episode_seed)
        cell, goal = draw_goal()
        obs, _ = env.reset(seed=episode_seed, options={"start_cell": starts[int(rng.integers(len(starts)))],
                                                       "goal": goal})
        return obs, cell, goal

    obs, goal_cell, goal = start()
    eval_goal = maze.cell_xy(maze.goal_cell)
    n = config.episode_steps
    cols: dict[str, list[Any]] = {k: [] for k in ("observations", "actions", "next_observations", "rewards",
                                                   "infos/goal", "infos/waypoint", "infos/goal_reached")}
    timeouts = np.zeros(n, bool)
    on_back = 0  # consecutive steps the ant has ended on its back
    for t in range(n):
        action, waypoint = controller.act(obs, goal)
        noise = rng.standard_normal(action.shape)
        action = np.clip(action + config.action_noise * noise, -1.0, 1.0)
        next_obs, _, _, _, info = env.step(action)
        for key, value in (("observations", obs), ("actions", action), ("next_observations", next_obs),
                           ("rewards", np.linalg.norm(next_obs[:2] - eval_goal) <= GOAL_RADIUS),
                           ("infos/goal", goal), ("infos/waypoint", waypoint),
                           ("infos/goal_reached", info["success"])):
            cols[key].append(value)
        obs = next_obs
        on_back = on_back + 1 if torso_up(next_obs) < 0.0 else 0
        if config.restart_after_flip is not None and on_back >= config.restart_after_flip and t < n - 1:
            timeouts[t] = True
            on_back = 0
            obs, goal_cell, goal = start()
        elif info["success"] and config.new_goal_on_reach:
            goal_cell, goal = draw_goal(exclude=goal_cell)
            env.set_goal(goal)
    timeouts[n - 1] = True
    out = {k: np.asarray(v, dtype=bool if k == "infos/goal_reached" else np.float32) for k, v in cols.items()}
    out["infos/success"] = out["rewards"] > 0
    out["terminals"] = out["infos/success"].copy() if config.goal_terminals else np.zeros(n, bool)
    out["timeouts"] = timeouts
    return out


def _metadata(spec: TaskSpec, maze: Maze, config: AntMazeBuildConfig, seed: int, arrays: dict[str, np.ndarray],
              dt: float, episode_starts: np.ndarray) -> dict[str, Any]:
    per_episode = np.maximum.reduceat(arrays["infos/success"], episode_starts)  # (E,) whether each succeeded
    return {
        "env_id": spec.env_id,
        "task": spec.name,
        "domain": ANTMAZE,
        "environment": f"prefmoe.envs.antmaze.D4RLAntMaze({maze.name!r}): {spec.env_id}'s maze and ant, D4RL's "
                       "29-d observation (qpos[:15], qvel[:14]), gymnasium-robotics x-y frame",
        "gymnasium_version": gym.__version__,
        "gymnasium_robotics_version": importlib.metadata.version("gymnasium-robotics"),
        "mujoco_version": importlib.metadata.version("mujoco"),
        "behaviour_algorithm": f"BFS waypoint planner + SAC goal-reaching ant (stable-baselines3 "
                               f"{stable_baselines3.__version__}, hidden sizes "
                               f"{list(config.train.net_arch) or 'default'})",
        "recipe": config.recipe(maze),
        "recipe_id": config.recipe_id(),
        "builder": "antmaze",
        "builder_config": config.to_json(),
        "seed": seed,
        "prefmoe_version": __version__,
        "reward": f"1 when the next x-y is within {GOAL_RADIUS} of the evaluation goal (D4RL's relabeling), else 0",
        "eval_start_cell": list(maze.start_cell),
        "eval_goal_cell": list(maze.goal_cell),
        "eval_goal_xy": maze.cell_xy(maze.goal_cell).tolist(),
        "play_goal_cells": [list(c) for c in maze.play_goal_cells],
        "n_commanded_goals_reached": int(arrays["infos/goal_reached"].sum()),
        "n_episodes_reaching_eval_goal": int(per_episode.sum()),
        "n_episodes": len(episode_starts),
        "n_flip_restarts": len(episode_starts) - config.episodes,
        "waypoint_speed": waypoint_speed(arrays, dt),
    }


def waypoint_speed(arrays: dict[str, np.ndarray], dt: float) -> float:
    """Mean speed (m/s) at which the ant closed the distance to its current waypoint: the controller's health in the
    maze (a walking controller makes about 1 m/s; one that learned to stand still makes about 0)."""
    wp = arrays["infos/waypoint"]
    before = np.linalg.norm(wp - arrays["observations"][:, :2], axis=1)
    after = np.linalg.norm(wp - arrays["next_observations"][:, :2], axis=1)
    return float(np.mean(before - after) / dt)


def _antmaze_task(task: str) -> TaskSpec:
    spec = get_task(task)
    if spec.domain != ANTMAZE:
        raise PrefMoEError(f"task {spec.name} is not an AntMaze task (domain {spec.domain})")
    return spec
