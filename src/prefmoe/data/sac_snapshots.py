"""Resumable SAC training with evaluated policy snapshots: the behaviour-policy half of the D4RL recipe.

Training runs in chunks of `eval_every` environment steps. After each chunk the deterministic policy is evaluated
and its actor kept as a snapshot; the chunk's replay-buffer rows, per-step infos, the snapshot and the full SAC
state (policy, target critics, optimizers, entropy coefficient, step counter) are written to a work folder with
`save_checkpoint` (safetensors + JSON, no pickle). A killed run restarted on the same folder continues after the
last complete chunk. The folder is named by the run's identity without its length (`SACTrainConfig.identity`): a
run with a larger `total_steps` continues a finished shorter one from its last chunk, and a shorter run on a longer
run's folder uses that run's first chunks.

Every chunk re-seeds python, numpy, torch, the action space and the environment from (seed, chunk index) and starts
fresh episodes (the cut episode's last transition is marked a timeout), so nothing but the saved state carries
across a chunk boundary: an interrupted and resumed run gives the same arrays as an uninterrupted one.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from tqdm.auto import tqdm

from prefmoe.checkpoint import checkpoint_exists, load_checkpoint, save_checkpoint
from prefmoe.config_base import ConfigDict
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import TaskSpec
from prefmoe.errors import PrefMoEError

# Step-info keys of the gymnasium MuJoCo v5 locomotion envs kept per transition (crowd criteria use them).
INFO_KEYS = ("x_position", "x_velocity", "reward_forward", "reward_ctrl", "reward_survive")

_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


@dataclass(frozen=True)
class SACTrainConfig(ConfigDict):
    """The behaviour-policy training run; one work folder per (environment, this config, seed)."""

    total_steps: int = 400_000
    """Environment steps of the whole run (the expert is the best snapshot within it)."""
    random_steps: int = 5_000
    """Uniform random steps before learning starts (SB3's `learning_starts`)."""
    eval_every: int = 10_000
    """Steps per chunk: a deterministic evaluation, a snapshot and a checkpoint after each."""
    eval_episodes: int = 3
    """Episodes per evaluation of the deterministic policy."""
    net_arch: tuple[int, ...] = ()
    """Hidden sizes of actor and critics; empty = SB3's default (256, 256)."""

    def validate(self) -> None:
        for name in ("total_steps", "eval_every", "eval_episodes"):
            self.require(getattr(self, name) >= 1, name, "at least 1")
        self.require(self.random_steps >= 0, "random_steps", "at least 0")
        self.require(self.total_steps % self.eval_every == 0, "total_steps",
                     f"a multiple of eval_every ({self.eval_every})")
        self.require(all(size >= 1 for size in self.net_arch), "net_arch", "positive sizes")

    @property
    def n_chunks(self) -> int:
        return self.total_steps // self.eval_every

    def identity(self) -> dict[str, Any]:
        """The fields that make two runs different runs: all but `total_steps`, since a run's first chunks do not
        depend on its length (constant learning rate, a buffer that keeps every step), so a longer run extends a
        shorter one in the same work folder."""
        d = asdict(self)
        d.pop("total_steps")
        d["net_arch"] = list(self.net_arch)
        return d

    def train_id(self, env_id: str, seed: int) -> str:
        """Short hash naming the work folder of this run (of its identity: runs that differ in length share it)."""
        text = json.dumps({"env_id": env_id, "seed": seed, **self.identity()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]


@dataclass
class TrainingRun:
    """What a (possibly partial) training run holds: evaluations and where its chunks are."""

    config: SACTrainConfig
    work_dir: Path
    evals: list[tuple[int, float]] = field(default_factory=list)
    """(environment step, evaluated return) of every snapshot so far, in order."""

    @property
    def chunks_done(self) -> int:
        return len(self.evals)

    def snapshot_actor(self, chunk: int) -> dict[str, torch.Tensor]:
        state, _ = load_checkpoint(self.work_dir / f"snapshot-{chunk:05d}")
        return state["actor"]

    def buffer(self, n_chunks: int) -> dict[str, np.ndarray]:
        """Replay-buffer rows and infos of the first `n_chunks` chunks, concatenated in step order."""
        parts = [load_checkpoint(self.work_dir / f"chunk-{k:05d}")[0] for k in range(n_chunks)]
        return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def make_sac(env: gym.Env, config: SACTrainConfig, seed: int) -> SAC:
    """SB3 SAC with default hyperparameters, a buffer that keeps every step, and the configured networks."""
    kwargs: dict[str, Any] = {}
    if config.net_arch:
        kwargs["policy_kwargs"] = {"net_arch": list(config.net_arch)}
    model = SAC("MlpPolicy", env, learning_starts=config.random_steps, buffer_size=config.total_steps, seed=seed,
                verbose=0, device="cpu", **kwargs)
    # A logger with no outputs: SB3's default one makes an empty /tmp/SB3-<date> folder at every learn() call.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def chunk_seed(seed: int, chunk: int, stream: int = 0) -> int:
    return int(np.random.SeedSequence([seed, chunk, stream]).generate_state(1)[0])


def train_sac(task: TaskSpec | None, config: SACTrainConfig, seed: int, work_dir: Path, resume: bool = True,
              stop: Callable[[list[tuple[int, float]]], bool] | None = None,
              on_chunk: Callable[[int], None] | None = None, progress: bool = True,
              env_fn: Callable[[], gym.Env] | None = None, run_name: str | None = None,
              info_keys: tuple[str, ...] = INFO_KEYS) -> TrainingRun:
    """Train (or continue training) until the budget is spent or `stop(evals)` is true after a chunk.

    `on_chunk(k)` runs after chunk k is saved (tests use it to simulate a kill). `env_fn` makes the training
    and evaluation environments instead of the task's (then `run_name` names the run in the work folder's
    metadata, in place of the task's env id); `info_keys` are the step-info keys kept per transition.
    """
    if env_fn is None:
        if task is None:
            raise PrefMoEError("train_sac needs a task or an env_fn")
        env_fn = functools.partial(make_env, task)
    name = run_name or (task.env_id if task is not None else "custom environment")
    work_dir = Path(work_dir)
    meta = {"env_id": name, "seed": seed, "config": {**config.identity(), "total_steps": config.total_steps}}
    state_path = work_dir / "state"
    if not resume:
        _discard(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)

    env = env_fn()
    model = make_sac(env, config, seed)
    run = TrainingRun(config=config, work_dir=work_dir)
    if checkpoint_exists(state_path):
        state, saved_meta = load_checkpoint(state_path)
        if not _same_run(saved_meta, meta):
            raise PrefMoEError(f"{work_dir}: work folder of a different training run ({saved_meta.get('env_id')}, "
                               f"seed {saved_meta.get('seed')}); use --no-resume or another --work-dir")
        _restore(model, state, run, config.n_chunks)
    if run.chunks_done >= config.n_chunks or (stop is not None and run.evals and stop(run.evals)):
        env.close()
        return run

    eval_env = env_fn()
    recorder = _InfoRecorder(info_keys)
    bar = tqdm(total=config.total_steps, initial=model.num_timesteps, desc=f"SAC {name}", unit="step",
               disable=None if progress else True)
    recorder.bar = bar
    try:
        for k in range(run.chunks_done, config.n_chunks):
            start = model.num_timesteps
            model.set_random_seed(chunk_seed(seed, k))
            model._last_obs = None  # fresh episodes each chunk: nothing but the saved state crosses the cut
            recorder.rows = []
            model.learn(total_timesteps=config.eval_every, reset_num_timesteps=False, callback=recorder,
                        progress_bar=False)
            rb = model.replay_buffer
            end = model.num_timesteps
            if not rb.dones[end - 1, 0]:
                rb.dones[end - 1, 0], rb.timeouts[end - 1, 0] = 1.0, 1.0
            chunk = {name: getattr(rb, name)[start:end, 0].copy() for name in _BUFFER_FIELDS}
            chunk.update(recorder.infos())
            ret = evaluate(model, eval_env, config.eval_episodes, chunk_seed(seed, k, stream=1))
            run.evals.append((end, ret))
            save_checkpoint(work_dir / f"chunk-{k:05d}", chunk)
            save_checkpoint(work_dir / f"snapshot-{k:05d}", {"actor": model.policy.actor.state_dict()},
                            {"step": end, "eval_return": ret})
            save_checkpoint(state_path, _state(model, run), meta)
            bar.set_postfix(eval_return=f"{ret:.0f}")
            if on_chunk is not None:
                on_chunk(k)
            if stop is not None and stop(run.evals):
                break
    finally:
        bar.close()
        env.close()
        eval_env.close()
    return run


def evaluate(model: SAC, env: gym.Env, episodes: int, seed: int) -> float:
    """Mean return of the deterministic policy over `episodes` episodes seeded from `seed`."""
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


class _InfoRecorder(BaseCallback):
    """Keeps the given keys of every step's info, in the order the replay buffer stores the steps."""

    def __init__(self, keys: tuple[str, ...] = INFO_KEYS) -> None:
        super().__init__()
        self.keys = keys
        self.rows: list[list[float]] = []
        self.bar: Any = None

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self.rows.append([float(info.get(k, np.nan)) for k in self.keys])
        if self.bar is not None:
            self.bar.update(1)
        return True

    def infos(self) -> dict[str, np.ndarray]:
        arr = np.asarray(self.rows, np.float64).reshape(len(self.rows), len(self.keys))
        return {f"infos/{k}": arr[:, i] for i, k in enumerate(self.keys)}


def _discard(work_dir: Path) -> None:
    """Remove a previous run's files; only ours, since --work-dir may name a folder that holds other things."""
    for pattern in ("state.*", "chunk-*.*", "snapshot-*.*"):
        for path in work_dir.glob(pattern):
            if path.suffix in (".json", ".safetensors"):
                path.unlink()


def _state(model: SAC, run: TrainingRun) -> dict[str, Any]:
    return {
        "parameters": model.get_parameters(),
        "log_ent_coef": model.log_ent_coef.detach().clone() if model.ent_coef_optimizer is not None else None,
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "evals": [list(e) for e in run.evals],
    }


def _same_run(saved: dict[str, Any], meta: dict[str, Any]) -> bool:
    """Whether a work folder's metadata names the same run as `meta`, whatever the two totals of steps."""
    def strip(m: dict[str, Any]) -> dict[str, Any]:
        return {**m, "config": {k: v for k, v in m.get("config", {}).items() if k != "total_steps"}}
    return strip(saved) == strip(meta)


def _restore(model: SAC, state: dict[str, Any], run: TrainingRun, n_chunks: int) -> None:
    """Load the saved state into `model` and `run`. A folder that holds more chunks than this run's `n_chunks` (a
    longer run of the same identity) gives this run its first `n_chunks` evaluations; nothing is left to train."""
    run.evals = [(int(s), float(r)) for s, r in state["evals"]]
    if run.chunks_done >= n_chunks:
        run.evals = run.evals[:n_chunks]
        return
    model.set_parameters(state["parameters"], exact_match=True)
    if state["log_ent_coef"] is not None:
        with torch.no_grad():
            model.log_ent_coef.copy_(state["log_ent_coef"])
    model.num_timesteps = int(state["num_timesteps"])
    model._n_updates = int(state["n_updates"])
    if run.chunks_done:
        rows = run.buffer(run.chunks_done)
        rb, n = model.replay_buffer, model.num_timesteps
        for name in _BUFFER_FIELDS:
            getattr(rb, name)[:n, 0] = rows[name]
        rb.pos, rb.full = n % rb.buffer_size, n >= rb.buffer_size
