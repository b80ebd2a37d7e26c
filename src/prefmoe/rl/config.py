"""IQL / behaviour-cloning configuration and its presets (data, not code)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from prefmoe.config_base import ConfigDict
from prefmoe.envs.tasks import TaskSpec
from prefmoe.errors import PrefMoEError, unknown_name


@dataclass(frozen=True)
class IQLConfig(ConfigDict):
    """Offline policy learning: the reference IQL hyperparameters (CORL) and the run schedule.

    `expectile`, `beta`, `eval_every`, `eval_episodes` and `final_eval_episodes` may be None: `resolve_config`
    fills them from the task registry (`TaskSpec.iql`: 0.7 / 3 for locomotion and MetaWorld, 0.9 / 10 for AntMaze).
    """

    algo: str = "iql"
    """`iql` or `bc` (behaviour cloning with the same actor: IQL's actor loss with every weight 1)."""
    steps: int = 100_000
    """Gradient updates."""
    batch_size: int = 256
    hidden_dim: int = 256
    """Width of every hidden layer of the Q, V and actor MLPs."""
    n_hidden: int = 2
    """Hidden layers per MLP."""
    lr: float = 3e-4
    """Adam learning rate of Q, V and actor (the actor's decays to 0 on a cosine schedule over `steps`)."""
    discount: float = 0.99
    polyak: float = 0.005
    """Target-Q update rate: target <- (1 - polyak) target + polyak Q."""
    expectile: float | None = None
    """Expectile tau of the value loss; None: the task's."""
    beta: float | None = None
    """Inverse temperature of the advantage weights exp(beta (Q - V)); None: the task's."""
    max_weight: float = 100.0
    """Advantage weights are clipped at this value."""
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    normalize_states: bool = True
    """Standardize observations with the dataset's mean and std (stored with the policy)."""
    reward_scaling: str = "corl"
    """`corl`, `pt` or `none` (see prefmoe.rl.reward_scaling)."""
    eval_every: int | None = 10_000
    """Updates between periodic evaluations (0: none); None: the task's paper value."""
    eval_episodes: int | None = 10
    """Episodes per periodic evaluation; None: the task's paper value."""
    final_eval_episodes: int | None = 50
    """Episodes of the final evaluation (the reported score); None: the task's paper value."""
    checkpoint_every: int = 10_000
    """Updates between resumable checkpoints (also written after every evaluation and at the end)."""
    log_every: int = 1_000
    """Updates between rows of metrics.csv (losses are averaged over them; no per-step host sync)."""
    seed: int = 0
    device: str = "auto"
    """`auto` (cuda if available), `cpu` or `cuda`."""
    compile: bool = False
    """torch.compile IQL's losses, forward and backward (prefmoe.rl.iql.Compiled): 10-14% more updates/s measured
    at the reference size (docs/performance.md) after a one-time compilation of 7-60 s, so it pays from a few
    thousand updates on; results equal the uncompiled update's within float tolerance (not bitwise); falls back to
    uncompiled, with a warning, where compiling fails."""


PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {"steps": 500, "eval_every": 250, "eval_episodes": 2, "final_eval_episodes": 2,
              "checkpoint_every": 250, "log_every": 50},
    # cpu and paper compile the update: its one-time compilation (10-60 s) is repaid within a few thousand updates.
    "cpu": {"steps": 100_000, "eval_every": 10_000, "eval_episodes": 10, "final_eval_episodes": 50,
            "checkpoint_every": 10_000, "log_every": 1_000, "compile": True},
    # The paper protocol: evaluation cadence and episodes from the task (10 every 5k; AntMaze 100 every 100k).
    "paper": {"steps": 1_000_000, "eval_every": None, "eval_episodes": None, "final_eval_episodes": None,
              "checkpoint_every": 50_000, "log_every": 5_000, "compile": True},
}


def preset_config(preset: str = "cpu", **overrides: Any) -> IQLConfig:
    """The preset's config with `overrides` (None values are ignored, so CLI defaults pass through)."""
    if preset not in PRESETS:
        raise unknown_name("preset", preset, PRESETS)
    values = dict(PRESETS[preset])
    values.update({k: v for k, v in overrides.items() if v is not None})
    return IQLConfig(**values)


def resolve_config(config: IQLConfig, task: TaskSpec) -> IQLConfig:
    """Fill the task-dependent fields left None and check the values."""
    iql = task.iql
    resolved = replace(
        config,
        expectile=iql.expectile if config.expectile is None else config.expectile,
        beta=iql.beta if config.beta is None else config.beta,
        eval_every=iql.eval_every if config.eval_every is None else config.eval_every,
        eval_episodes=iql.eval_episodes if config.eval_episodes is None else config.eval_episodes,
        final_eval_episodes=(iql.eval_episodes if config.final_eval_episodes is None
                             else config.final_eval_episodes),
    )
    _check(resolved)
    return resolved


def _check(c: IQLConfig) -> None:
    def fail(msg: str) -> None:
        raise PrefMoEError(f"IQL config: {msg}")

    if c.steps < 1:
        fail(f"steps must be positive, got {c.steps}")
    if c.batch_size < 1:
        fail(f"batch_size must be positive, got {c.batch_size}")
    if not 0.0 < float(c.expectile) < 1.0:  # type: ignore[arg-type]
        fail(f"expectile must lie in (0, 1), got {c.expectile}")
    for name in ("eval_every", "eval_episodes", "final_eval_episodes"):
        if getattr(c, name) < 0:
            fail(f"{name} must be >= 0, got {getattr(c, name)}")
    for name in ("checkpoint_every", "log_every"):
        if getattr(c, name) < 1:
            fail(f"{name} must be positive, got {getattr(c, name)}")
    if c.device not in ("auto", "cpu", "cuda"):
        fail(f"device must be auto, cpu or cuda, got {c.device!r}")
