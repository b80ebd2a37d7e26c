"""MetaWorld datasets: metaworld's scripted expert policies degraded by random actions, a replay-like pool.

Gaussian action noise alone never makes the scripted policies fail (they succeed at std 1.0), so each episode
replaces the scripted action by a uniform random one with probability `epsilon` and adds a little Gaussian noise
on top. Epsilon is graded over the episodes from `eps_max` (failures) down to `eps_min` (clean successes), in that
order, like the replay buffer of an agent that improves; a share of fully random episodes can come first (for
drawer-close, which random flailing still closes at eps 0.95).

Goals: `Meta-World/MT1` holds 50 goal/object configurations drawn from the env seed, and its task-select wrapper
re-samples one at every reset from the env's RNG (so episodes depend on the whole reset history). Here the
builder switches that off and picks the configuration of episode i itself from (seed, i), then resets with the
episode's own seed: every episode is reproducible on its own, and goals vary across episodes as in MetaWorld.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from prefmoe import __version__
from prefmoe.config_base import ConfigDict
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import METAWORLD, TaskSpec, get_task
from prefmoe.errors import PrefMoEError

# Info keys of MetaWorld's step info kept per transition (crowd criteria and success statistics use them).
_STEP_INFOS = ("success", "near_object", "grasp_success", "grasp_reward", "in_place_reward", "obj_to_target")


@dataclass(frozen=True)
class MetaWorldBuildConfig(ConfigDict):
    """How a MetaWorld dataset is collected (the seed is separate: it is not part of the recipe)."""

    episodes: int = 100
    """Episodes to collect; each runs the full 500-step horizon."""
    eps_max: float = 0.95
    """Random-action probability of the noisiest scripted episode (fails within 500 steps on most tasks)."""
    eps_min: float = 0.0
    """Random-action probability of the cleanest episode (the scripted policy succeeds)."""
    random_fraction: float = 0.5
    """Share of episodes, collected first, whose every action is uniform random. Half by default: with the graded
    episodes alone 84% of button-press episodes succeed, too few failures for a policy to show it can do better
    than the data; with half random about 40% do."""
    action_noise_std: float = 0.1
    """Std of the Gaussian noise added to every action before clipping to [-1, 1]."""

    def validate(self) -> None:
        self.require(self.episodes >= 1, "episodes", "at least 1")
        self.require(0.0 <= self.eps_min <= self.eps_max <= 1.0, "eps_min", f"in [0, eps_max = {self.eps_max}]")
        self.require(self.eps_max <= 1.0, "eps_max", "at most 1")
        self.require(0.0 <= self.random_fraction <= 1.0, "random_fraction", "in [0, 1]")
        self.require(self.action_noise_std >= 0, "action_noise_std", "at least 0")

    def recipe_id(self) -> str:
        """Short hash of the recipe, for cache keys: a changed recipe never reuses a stale file."""
        text = json.dumps({"builder": "metaworld", **asdict(self)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    def epsilons(self) -> np.ndarray:
        """Random-action probability of each episode in collection order: random ones, then eps_max -> eps_min."""
        n_random = int(round(self.random_fraction * self.episodes))
        graded = np.linspace(self.eps_max, self.eps_min, self.episodes - n_random) if self.episodes > n_random else []
        return np.concatenate([np.ones(n_random), graded]).astype(np.float64)

    def recipe(self, task: TaskSpec) -> str:
        return (
            f"{self.episodes} episodes of {task.horizon} steps of metaworld's scripted {task.env_id} policy; "
            f"each action replaced by a uniform random one with probability epsilon (first "
            f"{int(round(self.random_fraction * self.episodes))} episodes fully random, then epsilon graded "
            f"{self.eps_max} -> {self.eps_min}), Gaussian noise std {self.action_noise_std} added, clipped to [-1, 1]; "
            f"goal configuration and reset seed drawn per episode from (seed, episode index)"
        )


# Presets are data: drawer-close is closed by random flailing, so it needs fully random episodes to fail.
SCRIPTED_GAIN_WARNING = r"Constant\(s\) may be too high"
"""The text of the UserWarning MetaWorld's scripted policies give at every step where a gain exceeds the action
clip (the env clips actions to [-1, 1], as intended)."""

TASK_PRESETS: dict[str, MetaWorldBuildConfig] = {
    "drawer-close": MetaWorldBuildConfig(eps_max=0.98, random_fraction=0.3),
}


def default_config(task: str, **overrides: Any) -> MetaWorldBuildConfig:
    """The task's preset with `overrides` (None values ignored) applied."""
    spec = _metaworld_task(task)
    return TASK_PRESETS.get(spec.name, MetaWorldBuildConfig()).replace(**overrides)


def collect_metaworld(task: str, config: MetaWorldBuildConfig, seed: int = 0, progress: bool = True
                      ) -> OfflineDataset:
    """Collect the dataset in memory; identical for the same (task, config, seed)."""
    from metaworld.policies import ENV_POLICY_MAP

    spec = _metaworld_task(task)
    with warnings.catch_warnings():
        # MetaWorld's scripted policies warn that their gains exceed the action clip at every step where they do
        # (the env clips actions to [-1, 1], as intended): a third-party message, not about the data
        warnings.filterwarnings("ignore", message=SCRIPTED_GAIN_WARNING, category=UserWarning)
        env = make_env(spec, seed=seed)
        env.get_wrapper_attr("toggle_sample_tasks_on_reset")(False)
        goal_tasks = env.get_wrapper_attr("tasks")
        policy = ENV_POLICY_MAP[spec.env_id]()
        act_dim = int(np.prod(env.action_space.shape))
        low, high = env.action_space.low, env.action_space.high
        episodes: list[dict[str, np.ndarray]] = []
        bar = tqdm(total=config.episodes, desc=f"build {spec.name}", unit="ep", disable=None if progress else True)
        for i, eps in enumerate(config.epsilons()):
            rng = np.random.default_rng([seed, i])
            task_index = int(rng.integers(len(goal_tasks)))
            episode_seed = int(rng.integers(2**31 - 1))
            env.unwrapped.set_task(goal_tasks[task_index])
            episodes.append(_episode(env, policy, rng, eps, config.action_noise_std, act_dim, low, high,
                                     spec.horizon, task_index, episode_seed))
            bar.update(1)
        bar.close()
        env.close()
    arrays = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
    infos = {k[len("infos/"):]: v for k, v in arrays.items() if k.startswith("infos/")}
    n_success = int(sum(e["infos/success"].max() > 0 for e in episodes))
    metadata = {
        "env_id": spec.env_id,
        "task": spec.name,
        "gymnasium_version": gym.__version__,
        "metaworld_version": importlib.metadata.version("metaworld"),
        "behaviour_algorithm": f"metaworld scripted policy {type(policy).__name__} with random actions and noise",
        "recipe": config.recipe(spec),
        "recipe_id": config.recipe_id(),
        "builder": "metaworld",
        "builder_config": asdict(config),
        "seed": seed,
        "prefmoe_version": __version__,
        "n_successful_episodes": n_success,
    }
    return OfflineDataset(
        observations=arrays["observations"], actions=arrays["actions"], rewards=arrays["rewards"],
        next_observations=arrays["next_observations"], terminals=arrays["terminals"], timeouts=arrays["timeouts"],
        infos=infos, metadata=metadata, source=f"<build {spec.name}>",
    )


def build_metaworld(task: str, out: str | os.PathLike[str], config: MetaWorldBuildConfig | None = None,
                    seed: int = 0, progress: bool = True) -> Path:
    """Collect and write a D4RL-layout HDF5 at `out` (atomically: no partial file on failure)."""
    config = config or default_config(task)
    dataset = collect_metaworld(task, config, seed=seed, progress=progress)
    return save_hdf5(dataset, out)


def _episode(env: gym.Env, policy: Any, rng: np.random.Generator, eps: float, noise_std: float, act_dim: int,
             low: np.ndarray, high: np.ndarray, horizon: int, task_index: int, episode_seed: int
             ) -> dict[str, np.ndarray]:
    obs, _ = env.reset(seed=episode_seed)
    goal = np.asarray(env.unwrapped._target_pos, dtype=np.float32).copy()
    rows: dict[str, list[Any]] = {k: [] for k in ("observations", "actions", "rewards", "next_observations",
                                                   "random_action")}
    step_infos: dict[str, list[float]] = {k: [] for k in _STEP_INFOS}
    truncated = False
    for _ in range(horizon):
        # Draw every random number each step so the stream does not depend on which branch ran.
        replace_it, uniform, noise = rng.random() < eps, rng.uniform(low, high), rng.normal(size=act_dim)
        action = uniform if replace_it else np.asarray(policy.get_action(obs), dtype=np.float64)
        action = np.clip(action + noise_std * noise, low, high)
        next_obs, reward, terminated, truncated, info = env.step(action)
        rows["observations"].append(obs)
        rows["actions"].append(action)
        rows["rewards"].append(reward)
        rows["next_observations"].append(next_obs)
        rows["random_action"].append(replace_it)
        for k in _STEP_INFOS:
            step_infos[k].append(float(info.get(k, np.nan)))
        obs = next_obs
        if terminated or truncated:
            break
    n = len(rows["rewards"])
    if n != horizon or not truncated:
        raise PrefMoEError(f"{env.unwrapped.__class__.__name__}: episode ended after {n} steps, expected a "
                           f"{horizon}-step time limit (MetaWorld changed?)")
    timeouts = np.zeros(n, bool)
    timeouts[-1] = True
    rewards = np.asarray(rows["rewards"], np.float32)
    out = {
        "observations": np.asarray(rows["observations"], np.float32),
        "actions": np.asarray(rows["actions"], np.float32),
        "rewards": rewards,
        "next_observations": np.asarray(rows["next_observations"], np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": timeouts,
        "infos/task_reward": rewards.copy(),
        "infos/epsilon": np.full(n, eps, np.float32),
        "infos/episode_seed": np.full(n, episode_seed, np.int64),
        "infos/task_index": np.full(n, task_index, np.int64),
        "infos/goal": np.repeat(goal[None], n, axis=0),
        "infos/random_action": np.asarray(rows["random_action"], bool),
    }
    for k, v in step_infos.items():
        out[f"infos/{k}"] = np.asarray(v, np.float32)
    return out


def _metaworld_task(task: str) -> TaskSpec:
    spec = get_task(task)
    if spec.domain != METAWORLD:
        raise PrefMoEError(f"task {spec.name} is not a MetaWorld task (domain {spec.domain})")
    return spec

