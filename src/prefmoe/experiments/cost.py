"""What a sweep's unfinished cells will cost, estimated from the stage times of finished records.

A sweep at the cpu preset takes many core-hours, and the machine it continues on has a few hours of two cores, so
`prefmoe bench SPEC --list` says what each cell left would take and what all of them would. The estimate of a cell
is the sum of the stages it would still run:

- its reward model (cells of a reward model, unless the shared reward folder already holds a trained one, and only
  once among the cells that share it): the median `reward` / `shared reward` seconds of the records of the same
  model on the same task, else of that model on the other tasks, else the same of the registered model it derives
  from (`prefmoe` for a router variant: `models.registry.base_model`);
- its policy (stage `all`): the median `policy` seconds of the records with the same task, algorithm (IQL or BC)
  and number of updates, else the same task and algorithm scaled by the updates, else the same algorithm on the
  other tasks scaled by the updates (the networks have one width on every task; the evaluation episodes differ).

An estimate taken from other tasks or from another model is named so (`--list` prints `policy: other tasks`,
`reward: prefmoe's`). Relabeling and pools take seconds and are left out. Record times were measured under whatever
load their runners had (their `timings.machine` names the machine), so an estimate is a planning number, not a
benchmark.

The same estimate decides what a runner with a deadline starts (`bench SPEC --until`, a `Deadline`): a cell starts
only when now plus its estimate ends by the deadline, so a session's runners stop in time for its results to be
committed; a stage without an estimate counts as no time (it cannot be judged), and a cell that resumes a half-run
stage is judged as if it ran the whole stage.
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from prefmoe.experiments.pipeline import REFERENCE_METHODS, PipelineConfig, policy_config
from prefmoe.models.registry import base_model, model_names

REWARD_STAGES = ("reward", "shared reward")


@dataclass(frozen=True)
class StageEstimate:
    """One stage's estimated seconds, and where they come from when not from this stage's own records."""

    seconds: float
    borrowed: str = ""
    """`other tasks`, `prefmoe's` (the base model's records), `prefmoe's, other tasks`; empty for its own."""


@dataclass
class StageTimes:
    """Stage seconds of finished records: policy by (task, algo, updates), reward models by (task, model)."""

    policy: dict[tuple[str, str, int], list[float]] = field(default_factory=lambda: defaultdict(list))
    reward: dict[tuple[str, str], list[float]] = field(default_factory=lambda: defaultdict(list))
    machines: set[str] = field(default_factory=set)
    records: int = 0

    @classmethod
    def from_records(cls, records: Iterable[dict[str, Any]]) -> StageTimes:
        """Collect the stage times of `records`; each reward model counts once (the cells that share one all carry
        its time)."""
        times = cls()
        seen_rewards: set[tuple[str, str, Any, float]] = set()
        for record in records:
            timings, config = record.get("timings") or {}, record.get("config") or {}
            stages = timings.get("stages") or {}
            task, model = config.get("task"), config.get("model")
            if not stages or task is None or model is None:
                continue
            times.records += 1
            if timings.get("machine"):
                times.machines.add(str(timings["machine"]))
            policy = (record.get("result") or {}).get("policy_config") or {}
            if "policy" in stages and policy.get("algo") and policy.get("steps"):
                times.policy[(task, policy["algo"], int(policy["steps"]))].append(float(stages["policy"]["seconds"]))
            for name in REWARD_STAGES:
                if name in stages:
                    seconds = float(stages[name]["seconds"])
                    key = (task, model, config.get("seed"), seconds)
                    if key not in seen_rewards:
                        seen_rewards.add(key)
                        times.reward[(task, model)].append(seconds)
        return times

    def policy_seconds(self, task: str, algo: str, steps: int) -> StageEstimate | None:
        """Median policy seconds of this task, algorithm and updates; else of this task and algorithm, scaled by
        the updates; else of this algorithm on the other tasks, scaled by the updates; None without any."""
        exact = self.policy.get((task, algo, steps))
        if exact:
            return StageEstimate(statistics.median(exact))
        scaled = [s * steps / n for (t, a, n), secs in self.policy.items() if (t, a) == (task, algo) for s in secs]
        if scaled:
            return StageEstimate(statistics.median(scaled))
        other = [s * steps / n for (_, a, n), secs in self.policy.items() if a == algo for s in secs]
        return StageEstimate(statistics.median(other), "other tasks") if other else None

    def reward_seconds(self, task: str, model: str) -> StageEstimate | None:
        """Median reward-model seconds of this model on this task, else on the other tasks, else the same of the
        registered model it derives from (and so on up); None without any."""
        whose = ""  # the model whose records stand in: "" for this model's own
        while model is not None:
            exact = self.reward.get((task, model))
            if exact:
                return StageEstimate(statistics.median(exact), whose)
            other = [s for (_, m), secs in self.reward.items() if m == model for s in secs]
            if other:
                return StageEstimate(statistics.median(other), f"{whose}, other tasks" if whose else "other tasks")
            model = base_model(model) if model in model_names() else None
            whose = f"{model}'s"
        return None


@dataclass(frozen=True)
class CellCost:
    """Estimated seconds of one cell's remaining stages, and the stages it runs that have no estimate."""

    seconds: float
    """The sum over the stages with an estimate."""
    unknown: tuple[str, ...] = ()
    """Stages the cell runs without an estimate (`reward`, `policy`): no record of that model or task yet."""
    borrowed: tuple[tuple[str, str], ...] = ()
    """(stage, where from) of the stages estimated from other tasks' or another model's records."""

    def words(self) -> str:
        """The estimate as `--list` prints it: `~37 min (policy: other tasks)`, `~4 min + policy ?`."""
        known = [f"~{hours(self.seconds)}"] if self.seconds or not self.unknown else []
        note = f" ({'; '.join(f'{stage}: {source}' for stage, source in self.borrowed)})" if self.borrowed else ""
        return " + ".join([*(k + note for k in known), *(f"{part} ?" for part in self.unknown)])


def cell_cost(config: PipelineConfig, times: StageTimes, reward_pending: bool) -> CellCost:
    """What `config` would still run: its reward model when `reward_pending` (not trained yet, and not counted for
    another cell that shares it), its policy when its stage is `all`."""
    parts: dict[str, StageEstimate | None] = {}
    if config.model not in REFERENCE_METHODS and reward_pending:
        parts["reward"] = times.reward_seconds(config.task, config.model)
    if config.stage == "all":
        policy = policy_config(config, config.task_spec())
        parts["policy"] = times.policy_seconds(config.task, policy.algo, policy.steps)
    return CellCost(sum(s.seconds for s in parts.values() if s is not None),
                    tuple(name for name, s in parts.items() if s is None),
                    tuple((name, s.borrowed) for name, s in parts.items() if s is not None and s.borrowed))


@dataclass(frozen=True)
class Deadline:
    """A time a runner must be done by, and the stage times its cells' estimates come from."""

    until: float
    """Seconds since the epoch."""
    times: StageTimes

    def fits(self, config: PipelineConfig, reward_pending: bool, now: float | None = None) -> bool:
        """Whether `config`, started `now` (default: this moment), is estimated to end by the deadline."""
        cost = cell_cost(config, self.times, reward_pending)
        return (time.time() if now is None else now) + cost.seconds <= self.until


def hours(seconds: float) -> str:
    """`35 min` under two hours, else `4.2 h`."""
    return f"{seconds / 60:.0f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"
