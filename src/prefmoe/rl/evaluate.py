"""Policy evaluation: seeded rollouts of the policy mean, D4RL normalized score or success rate, 95% intervals.

Evaluation seeds. Episode i of an evaluation of a run with seed s resets its environment with
`EVAL_SEED_BASE + 1000 * s + i`; MetaWorld environments are built with `EVAL_SEED_BASE + 1000 * s`, which draws
their 50 goal configurations (the task-select wrapper then picks one per reset). The dataset builders build
their environments with the dataset seed (small integers) and reset episodes with hashed 31/32-bit seeds
(`np.random.default_rng([seed, i])`, `SeedSequence`), so an evaluation episode repeats a data episode only if
such a hash hits one of the few evaluation seeds (probability about 1e-8 per run) and, on MetaWorld, the goal
configurations also come from another env seed. Every evaluation of one run uses the same episodes (periodic
and final, which makes them comparable), and a re-evaluation of a checkpoint reproduces them exactly. Runs with
different seeds get disjoint evaluation seeds for up to 1000 episodes per evaluation.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import SUCCESS_RATE, TaskSpec
from prefmoe.errors import PrefMoEError
from prefmoe.rl.networks import GaussianActor

EVAL_SEED_BASE = 1_000_000
Z95 = 1.959963984540054


def eval_seeds(run_seed: int, n_episodes: int) -> list[int]:
    """The reset seeds of an evaluation of the run with seed `run_seed` (see the module docstring)."""
    return [EVAL_SEED_BASE + 1000 * run_seed + i for i in range(n_episodes)]


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion, in [0, 1] (well-behaved at 0 and n successes)."""
    if n <= 0:
        raise PrefMoEError("a success-rate interval needs at least one episode")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_interval(values: np.ndarray, z: float = Z95) -> tuple[float, float]:
    """Normal-approximation interval of the mean: mean +- z * std / sqrt(n) (zero width for one value)."""
    values = np.asarray(values, dtype=np.float64)
    mean = float(values.mean())
    if values.size < 2:
        return mean, mean
    half = z * float(values.std(ddof=1)) / math.sqrt(values.size)
    return mean - half, mean + half


@dataclass
class EvalResult:
    """One evaluation: per-episode returns (and successes) and the task's metric with its 95% interval."""

    task: str
    metric: str
    returns: list[float]
    lengths: list[int]
    seeds: list[int]
    successes: list[bool] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return len(self.returns)

    def __repr__(self) -> str:
        returns = np.asarray(self.returns, dtype=np.float64)
        success = "" if self.successes is None else f", success rate {100 * np.mean(self.successes):.1f}%"
        spread = f" +- {returns.std():.1f}" if returns.size else ""
        return (f"EvalResult({self.task}: {self.episodes} episodes, return mean "
                f"{returns.mean() if returns.size else float('nan'):.1f}{spread}{success})")

    def scores(self, task: TaskSpec) -> np.ndarray:
        """(E,) per-episode score in percent: normalized score, or 100 * success."""
        if self.metric == SUCCESS_RATE:
            return 100.0 * np.asarray(self.successes, dtype=np.float64)
        return np.array([task.normalized_score(r) for r in self.returns])

    def summary(self, task: TaskSpec) -> dict[str, Any]:
        """metric, score (percent), ci95 [lo, hi] (percent), episodes, returns, return_mean, ..."""
        scores = self.scores(task)
        if self.metric == SUCCESS_RATE:
            lo, hi = wilson_interval(int(sum(self.successes or [])), self.episodes)
            ci, ci_method = [100.0 * lo, 100.0 * hi], "wilson"
        else:
            ci, ci_method = list(mean_interval(scores)), "normal"
        out = {
            "task": self.task, "metric": self.metric, "score": float(scores.mean()), "ci95": ci,
            "ci_method": ci_method, "episodes": self.episodes, "returns": self.returns,
            "return_mean": float(np.mean(self.returns)), "lengths": self.lengths, "seeds": self.seeds,
        }
        if self.successes is not None:
            out["successes"] = self.successes
        out.update(self.extra)
        return out


EpisodeCallback = Callable[[int, float], None]
"""Called after each episode with its index and return (progress display)."""


def evaluate_policy(actor: GaussianActor, task: TaskSpec, n_episodes: int, run_seed: int = 0,
                    max_steps: int | None = None, on_episode: EpisodeCallback | None = None) -> EvalResult:
    """Roll out the policy mean for `n_episodes` seeded episodes (each up to the task's horizon or `max_steps`)."""
    if n_episodes < 1:
        raise PrefMoEError(f"evaluation needs at least one episode, got {n_episodes}")
    seeds = eval_seeds(run_seed, n_episodes)
    limit = task.horizon if max_steps is None else min(max_steps, task.horizon)
    was_training = actor.training
    actor.eval()
    env = make_env(task, seed=EVAL_SEED_BASE + 1000 * run_seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # MetaWorld warns about its observation-space bounds on every reset
            returns, lengths, successes = _rollouts(actor, env, seeds, limit, on_episode)
    finally:
        env.close()
        actor.train(was_training)
    return EvalResult(task=task.name, metric=task.metric, returns=returns, lengths=lengths, seeds=seeds,
                      successes=successes if task.metric == SUCCESS_RATE else None)


def evaluate_in_env(policy: Any, env: gym.Env, n_episodes: int = 10, seed: int | None = 0,
                    max_steps: int | None = None, on_episode: EpisodeCallback | None = None) -> EvalResult:
    """Roll out `policy` for `n_episodes` episodes of any gymnasium environment (Stable-Baselines3's
    evaluate_policy, with this module's result): `policy` is anything with SB3's `predict(obs, deterministic=True)
    -> (action, state)`, such as the actor `load_policy` returns or an SB3 model. Episode i resets with seed
    `seed + i` (`seed=None`: unseeded), runs until the environment ends it or for `max_steps`, and its actions are
    clipped to a Box action space; the environment is left open. SB3's (mean_reward, std_reward) are
    `np.mean(result.returns)`, `np.std(result.returns)`; `result.successes` holds `info["success"]` per episode.
    """
    if n_episodes < 1:
        raise PrefMoEError(f"evaluation needs at least one episode, got {n_episodes}")
    seeds: list[int | None] = [None if seed is None else seed + i for i in range(n_episodes)]
    returns, lengths, successes = _rollouts(policy, env, seeds, max_steps, on_episode)
    spec = getattr(env, "spec", None)
    name = spec.id if spec is not None else type(getattr(env, "unwrapped", env)).__name__
    return EvalResult(task=name, metric="return", returns=returns, lengths=lengths,
                      seeds=[s for s in seeds if s is not None], successes=successes)


def _rollouts(policy: Any, env: gym.Env, seeds: Sequence[int | None], limit: int | None,
              on_episode: EpisodeCallback | None) -> tuple[list[float], list[int], list[bool]]:
    """(returns, lengths, successes) of one episode per reset seed, acting with `policy.predict`."""
    space = env.action_space
    bounds = (np.asarray(space.low, np.float32), np.asarray(space.high, np.float32)) if isinstance(
        space, gym.spaces.Box) else None
    returns, lengths, successes = [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, success, t = 0.0, False, 0
        while limit is None or t < limit:
            action, _ = policy.predict(obs, deterministic=True)  # (A,)
            obs, reward, terminated, truncated, info = env.step(action if bounds is None else np.clip(action, *bounds))
            total += float(reward)
            success = success or bool(info.get("success", False))
            t += 1
            if terminated or truncated:
                break
        returns.append(total)
        lengths.append(t)
        successes.append(success)
        if on_episode is not None:
            on_episode(len(returns) - 1, total)
    return returns, lengths, successes
