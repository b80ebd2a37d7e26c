"""IQL / behaviour-cloning configuration and its presets (data, not code)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar

from prefmoe.config_base import ConfigDict
from prefmoe.device import DEVICES
from prefmoe.envs.tasks import TaskSpec
from prefmoe.rl.reward_scaling import SCALINGS

ALGOS = ("iql", "bc")
"""The names of the offline algorithms (prefmoe.rl.algorithm.ALGORITHMS holds their classes under them)."""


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
    """Transitions per gradient update."""
    hidden_dim: int = 256
    """Width of every hidden layer of the Q, V and actor MLPs."""
    n_hidden: int = 2
    """Hidden layers per MLP."""
    lr: float = 3e-4
    """Adam learning rate of Q, V and actor (the actor's decays to 0 on a cosine schedule over `steps`)."""
    discount: float = 0.99
    """Discount gamma of the Q targets."""
    polyak: float = 0.005
    """Target-Q update rate: target <- (1 - polyak) target + polyak Q."""
    expectile: float | None = None
    """Expectile tau of the value loss; None: the task's."""
    beta: float | None = None
    """Inverse temperature of the advantage weights exp(beta (Q - V)); None: the task's."""
    max_weight: float = 100.0
    """Advantage weights are clipped at this value."""
    log_std_min: float = -20.0
    """Lower clamp of the Gaussian actor's log standard deviation."""
    log_std_max: float = 2.0
    """Upper clamp of the Gaussian actor's log standard deviation."""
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
    """Seed of the networks' initialization, the batches and the evaluation episodes."""
    device: str = "auto"
    """`auto` (cuda if available), `cpu` or `cuda`."""
    compile: bool = False
    """torch.compile IQL's losses, forward and backward (prefmoe.rl.iql.Compiled): 10-14% more updates/s measured
    at the reference size (docs/performance.md) after a one-time compilation of 7-60 s, so it pays from a few
    thousand updates on; results equal the uncompiled update's within float tolerance (not bitwise); falls back to
    uncompiled, with a warning, where compiling fails."""


    choices: ClassVar[dict[str, Any]] = {"algo": ALGOS, "reward_scaling": SCALINGS, "device": DEVICES}

    def validate(self) -> None:
        for name in ("steps", "batch_size", "hidden_dim", "n_hidden", "checkpoint_every", "log_every"):
            self.require(getattr(self, name) >= 1, name, "positive")
        for name in ("eval_every", "eval_episodes", "final_eval_episodes", "max_weight"):
            value = getattr(self, name)
            self.require(value is None or value >= 0, name, "at least 0")
        self.require(self.lr > 0, "lr", "positive")
        self.require(0 <= self.discount <= 1, "discount", "in [0, 1]")
        self.require(0 < self.polyak <= 1, "polyak", "in (0, 1]")
        self.require(self.expectile is None or 0 < self.expectile < 1, "expectile", "in (0, 1)")
        self.require(self.log_std_min < self.log_std_max, "log_std_min", "below log_std_max")


PRESETS: dict[str, IQLConfig] = {
    "smoke": IQLConfig(steps=500, eval_every=250, eval_episodes=2, final_eval_episodes=2, checkpoint_every=250,
                       log_every=50),
    # cpu and paper compile the update: its one-time compilation (10-60 s) is repaid within a few thousand updates.
    "cpu": IQLConfig(steps=100_000, eval_every=10_000, eval_episodes=10, final_eval_episodes=50,
                     checkpoint_every=10_000, log_every=1_000, compile=True),
    # The paper protocol: evaluation cadence and episodes from the task (10 every 5k; AntMaze 100 every 100k).
    "paper": IQLConfig(steps=1_000_000, eval_every=None, eval_episodes=None, final_eval_episodes=None,
                       checkpoint_every=50_000, log_every=5_000, compile=True),
}


TASK_SETTINGS: dict[str, dict[str, dict[str, Any]]] = {
    # 100k updates: oracle 11.7 under zero's 20.7 (fragile policies); 300k: oracle 39.4, zero 22.5, BC 19.4
    "cpu": {"hopper-medium-replay": {"steps": 300_000}},
}
"""Per preset, the tasks whose IQL settings at that budget differ from the preset's, as IQLConfig fields: what opened
a task's headroom in the trials of docs/results/headroom-trials/ (issue 17). A run's own settings (a cell's
`policy_steps`, a `policy train` flag) still win. Data, not code: a change here makes the records of that task's
cells stale (`experiments.sweep`), so they run again."""


def preset_config(preset: str = "cpu", task: str | None = None, **overrides: Any) -> IQLConfig:
    """PRESETS[preset] with `task`'s TASK_SETTINGS for that preset, then `overrides` (IQLConfig.from_preset: None
    keeps the value below it)."""
    settings = TASK_SETTINGS.get(preset, {}).get(task, {}) if task is not None else {}
    given = {k: v for k, v in overrides.items() if v is not None}
    return IQLConfig.from_preset(PRESETS, preset, "preset", **{**settings, **given})


def resolve_config(config: IQLConfig, task: TaskSpec) -> IQLConfig:
    """Fill the task-dependent fields left None (the values are checked on construction)."""
    iql = task.iql
    return replace(
        config,
        expectile=iql.expectile if config.expectile is None else config.expectile,
        beta=iql.beta if config.beta is None else config.beta,
        eval_every=iql.eval_every if config.eval_every is None else config.eval_every,
        eval_episodes=iql.eval_episodes if config.eval_episodes is None else config.eval_episodes,
        final_eval_episodes=(iql.eval_episodes if config.final_eval_episodes is None
                             else config.final_eval_episodes),
    )
