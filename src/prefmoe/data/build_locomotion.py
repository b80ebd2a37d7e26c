"""Locomotion datasets with the D4RL recipe (../shared/data/README.md): one SAC run feeds every variant.

- medium: rollouts of the stochastic policy of the first snapshot whose evaluated return reached the medium
  threshold;
- medium-replay: the replay buffer from step 0 up to that snapshot (random steps included);
- expert: rollouts of the stochastic best-evaluated snapshot (SAC's return oscillates, so not the last one);
- medium-expert: medium rollouts followed by expert rollouts;
- random: rollouts of a uniform random policy (no training).

The training work folder is keyed by (environment, training config, seed), so building medium-replay and then
medium-expert of the same robot reuses one run; medium and medium-replay train only until the threshold is reached,
and a later expert build continues that run.
"""

from __future__ import annotations

import hashlib
import json
import os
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
from prefmoe.config_base import ConfigDict
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.sac_snapshots import INFO_KEYS, SACTrainConfig, TrainingRun, chunk_seed, make_sac, train_sac
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import LOCOMOTION, TaskSpec, get_task
from prefmoe.errors import PrefMoEError

# Deterministic-evaluation return that counts as "medium" (about D4RL's medium level, normalized ~40):
# hopper 1,400 = 43.7 and halfcheetah 4,500 = 38.5 (the shared files), walker2d 1,850 = 40.3.
MEDIUM_THRESHOLDS: dict[str, float] = {"hopper": 1400.0, "halfcheetah": 4500.0, "walker2d": 1850.0}

KINDS = ("medium", "medium-replay", "expert", "medium-expert", "random")

# Streams of chunk_seed used for rollouts (the training chunks use streams 0 and 1).
_ROLLOUT_STREAMS = {"medium": 2, "expert": 3, "random": 4}


@dataclass(frozen=True)
class LocomotionBuildConfig(ConfigDict):
    """How a locomotion dataset is built; `train` names the shared SAC run."""

    train: SACTrainConfig = field(default_factory=SACTrainConfig)
    """The behaviour-policy training run."""
    medium_threshold: float | None = None
    """Evaluated return of the medium snapshot; None = the robot's default in MEDIUM_THRESHOLDS."""
    rollout_steps: int = 100_000
    """Transitions of policy rollouts: the medium, expert and random datasets, and each half of medium-expert."""

    def validate(self) -> None:
        self.require(self.rollout_steps >= 1, "rollout_steps", "at least 1")

    def threshold(self, robot: str) -> float:
        return float(self.medium_threshold if self.medium_threshold is not None else MEDIUM_THRESHOLDS[robot])

    def recipe_id(self) -> str:
        """Short hash of the recipe, for cache keys."""
        d = asdict(self)
        d["train"]["net_arch"] = list(self.train.net_arch)
        text = json.dumps({"builder": "locomotion", **d}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]


def default_work_dir(out: Path, task: TaskSpec, train: SACTrainConfig, seed: int) -> Path:
    """The training work folder next to `out`, shared by every variant of the robot with the same run."""
    return Path(out).parent / f"sac-{task.env_id}-{train.train_id(task.env_id, seed)}-seed{seed}.work"


def build_locomotion(task: str, out: str | os.PathLike[str], config: LocomotionBuildConfig | None = None,
                     seed: int = 0, work_dir: str | os.PathLike[str] | None = None, resume: bool = True,
                     threads: int | None = 1, progress: bool = True,
                     on_chunk: Callable[[int], None] | None = None) -> Path:
    """Train (or reuse) the SAC run, then write the task's dataset atomically at `out`.

    `threads` sets torch's intra-op threads for the build (None leaves it); `on_chunk(k)` is called after each
    saved training chunk.
    """
    spec = get_task(task)
    if spec.domain != LOCOMOTION:
        raise PrefMoEError(f"task {spec.name} is not a locomotion task (domain {spec.domain})")
    config = config or LocomotionBuildConfig()
    out = Path(out)
    kind = spec.dataset_kind
    robot = spec.name[: -len(kind) - 1]
    threshold = config.threshold(robot)
    work = Path(work_dir) if work_dir is not None else default_work_dir(out, spec, config.train, seed)
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        meta: dict[str, Any] = {}
        if kind == "random":
            random_seed = chunk_seed(seed, 0, _ROLLOUT_STREAMS["random"])
            arrays = _rollouts(spec, None, config, config.rollout_steps, random_seed, progress)
            meta["behaviour_algorithm"] = "uniform random policy"
            meta["recipe"] = f"{config.rollout_steps} steps of a uniform random policy"
        else:
            def reached(evals: list[tuple[int, float]]) -> bool:
                return any(r >= threshold for _, r in evals)

            stop = reached if kind in ("medium", "medium-replay") else None
            run = train_sac(spec, config.train, seed, work, resume=resume, stop=stop, on_chunk=on_chunk,
                            progress=progress)
            arrays, meta = _variant(spec, kind, run, config, threshold, seed, progress)
            meta["behaviour_algorithm"] = f"SAC (stable-baselines3 {stable_baselines3.__version__}, default " \
                                          f"hyperparameters{_net_note(config.train)})"
            meta["evals"] = [list(e) for e in run.evals]
            meta["medium_return_threshold"] = threshold
            meta["training_work_dir"] = str(work)
        infos = {k[len("infos/"):]: v for k, v in arrays.items() if k.startswith("infos/")}
        meta.update({
            "env_id": spec.env_id,
            "task": spec.name,
            "gymnasium_version": gym.__version__,
            "builder": "locomotion",
            "builder_config": json.loads(json.dumps(asdict(config))),
            "recipe_id": config.recipe_id(),
            "seed": seed,
            "prefmoe_version": __version__,
        })
        dataset = OfflineDataset(
            observations=arrays["observations"], actions=arrays["actions"], rewards=arrays["rewards"],
            next_observations=arrays["next_observations"], terminals=arrays["terminals"],
            timeouts=arrays["timeouts"], infos=infos, metadata=meta, source=f"<build {spec.name}>",
        )
        return save_hdf5(dataset, out)
    finally:
        torch.set_num_threads(previous_threads)


def _variant(spec: TaskSpec, kind: str, run: TrainingRun, config: LocomotionBuildConfig, threshold: float,
             seed: int, progress: bool) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    evals = run.evals
    medium_chunk = next((k for k, (_, r) in enumerate(evals) if r >= threshold), None)
    best_chunk = int(np.argmax([r for _, r in evals]))
    meta: dict[str, Any] = {}
    if medium_chunk is None and kind != "expert":
        best_step, best = evals[best_chunk]
        raise PrefMoEError(
            f"{spec.name}: no snapshot reached the medium threshold {threshold:g} in {evals[-1][0]} steps (best "
            f"evaluated return {best:.1f} at step {best_step}); raise --total-steps or lower --medium-threshold"
        )
    if medium_chunk is not None:
        meta["medium_step"] = evals[medium_chunk][0]
        meta["medium_eval_return"] = evals[medium_chunk][1]
    if kind in ("expert", "medium-expert"):
        meta["expert_step"], meta["expert_eval_return"] = evals[best_chunk]
    n = config.rollout_steps
    if kind == "medium-replay":
        rows = run.buffer(medium_chunk + 1)
        dones, timeouts = rows["dones"] > 0.5, rows["timeouts"] > 0.5
        timeouts[-1] = True  # the end of the collected data
        arrays = {
            "observations": rows["observations"], "next_observations": rows["next_observations"],
            "actions": rows["actions"], "rewards": rows["rewards"],
            "terminals": dones & ~timeouts, "timeouts": timeouts,
            **{k: v for k, v in rows.items() if k.startswith("infos/")},
        }
        meta["recipe"] = (f"replay buffer of SAC from step 0 to the medium snapshot at step {meta['medium_step']} "
                          f"(first {config.train.random_steps} steps uniform random)")
        return _finish(arrays), meta
    medium = expert = None
    if kind in ("medium", "medium-expert"):
        medium = _rollouts(spec, run.snapshot_actor(medium_chunk), config, n,
                           chunk_seed(seed, 0, _ROLLOUT_STREAMS["medium"]), progress)
        meta["medium_episode_return_mean"] = _return_mean(medium)
    if kind in ("expert", "medium-expert"):
        expert = _rollouts(spec, run.snapshot_actor(best_chunk), config, n,
                           chunk_seed(seed, 0, _ROLLOUT_STREAMS["expert"]), progress)
        meta["expert_episode_return_mean"] = _return_mean(expert)
    if kind == "medium":
        meta["recipe"] = f"{n} steps of the stochastic medium policy"
        return medium, meta
    if kind == "expert":
        meta["recipe"] = f"{n} steps of the stochastic best-evaluated (expert) snapshot"
        return expert, meta
    meta["recipe"] = (f"{n} steps of the stochastic medium policy followed by {n} steps of the stochastic "
                      f"best-evaluated (expert) snapshot")
    return {k: np.concatenate([medium[k], expert[k]]) for k in medium}, meta


def _rollouts(spec: TaskSpec, actor: dict[str, torch.Tensor] | None, config: LocomotionBuildConfig, n: int,
              seed: int, progress: bool) -> dict[str, np.ndarray]:
    """`n` transitions of the stochastic snapshot policy (or uniform random actions when `actor` is None)."""
    env = make_env(spec)
    model = None
    if actor is not None:
        model = make_sac(env, config.train, seed)
        model.policy.actor.load_state_dict(actor)
    # One seed fixes the torch sampling of the policy, the action-space sampling and every episode's reset.
    torch.manual_seed(seed)
    env.action_space.seed(seed)
    cols: dict[str, list[Any]] = {k: [] for k in ("observations", "actions", "rewards", "next_observations",
                                                   "terminals", "timeouts")}
    info_rows: list[list[float]] = []
    bar = tqdm(total=n, desc=f"rollouts {spec.name}", unit="step", disable=None if progress else True)
    episode = 0
    obs, _ = env.reset(seed=seed)
    while len(cols["rewards"]) < n:
        if model is None:
            action = env.action_space.sample()
        else:
            action, _ = model.predict(obs, deterministic=False)
        next_obs, reward, terminated, truncated, info = env.step(action)
        last = len(cols["rewards"]) == n - 1
        for k, v in (("observations", obs), ("actions", action), ("rewards", reward), ("next_observations", next_obs),
                     ("terminals", terminated), ("timeouts", (truncated or last) and not terminated)):
            cols[k].append(v)
        info_rows.append([float(info.get(k, np.nan)) for k in INFO_KEYS])
        bar.update(1)
        obs = next_obs
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=seed + episode)
    bar.close()
    env.close()
    arrays = {k: np.asarray(v) for k, v in cols.items()}
    infos = np.asarray(info_rows, np.float64)
    arrays.update({f"infos/{k}": infos[:, i] for i, k in enumerate(INFO_KEYS)})
    return _finish(arrays)


def _finish(arrays: dict[str, Any]) -> dict[str, np.ndarray]:
    """D4RL dtypes; info columns the environment never gave (all NaN, e.g. reward_survive of HalfCheetah) dropped."""
    out: dict[str, np.ndarray] = {}
    for k, v in arrays.items():
        v = np.asarray(v)
        if k in ("terminals", "timeouts"):
            out[k] = v.astype(bool)
        elif k.startswith("infos/"):
            if not np.isnan(v).all():
                out[k] = v.astype(np.float32)
        else:
            out[k] = v.astype(np.float32)
    return out


def _return_mean(arrays: dict[str, np.ndarray]) -> float:
    ends = np.flatnonzero(arrays["terminals"] | arrays["timeouts"])
    sums = np.add.reduceat(arrays["rewards"].astype(np.float64), np.concatenate([[0], ends[:-1] + 1]))
    return float(sums.mean())


def _net_note(train: SACTrainConfig) -> str:
    return f", hidden sizes {list(train.net_arch)}" if train.net_arch else ""

