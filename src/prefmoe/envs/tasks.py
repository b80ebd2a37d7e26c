"""The task registry: every task the paper uses, with its environment, horizon, metric and IQL defaults."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from prefmoe.errors import PrefMoEError, close_matches

LOCOMOTION = "locomotion"
ANTMAZE = "antmaze"
METAWORLD = "metaworld"

NORMALIZED_SCORE = "normalized_score"
SUCCESS_RATE = "success_rate"
METRIC_NAMES = {NORMALIZED_SCORE: "normalized score", SUCCESS_RATE: "success rate"}
"""A policy or dataset score's metric in words."""


@dataclass(frozen=True)
class IQLDefaults:
    """IQL hyperparameters that differ by domain (Kostrikov et al.; CORL's reference values)."""

    expectile: float = 0.7
    """Expectile tau of the value loss."""
    beta: float = 3.0
    """Inverse temperature of advantage-weighted regression."""
    reward_transform: str = "locomotion_scale"
    """`locomotion_scale`: r * horizon / (max - min episode return); `minus_one`: r - 1 (AntMaze)."""
    eval_episodes: int = 10
    """Episodes per periodic evaluation at the paper preset."""
    eval_every: int = 5_000
    """Updates between evaluations at the paper preset."""


@dataclass(frozen=True)
class TaskSpec:
    """One offline task: where its data comes from and how a policy on it is scored."""

    name: str
    """Registry name, e.g. `hopper-medium-replay` or `button-press`."""
    domain: str
    """`locomotion`, `antmaze` or `metaworld`."""
    env_id: str
    """The gymnasium id (for MetaWorld the v3 task name used with `Meta-World/MT1`)."""
    horizon: int
    """Episode length limit of the environment."""
    metric: str
    """`normalized_score` (D4RL) or `success_rate`."""
    ref_min_score: float | None = None
    """D4RL's random-policy reference return (normalized score 0)."""
    ref_max_score: float | None = None
    """D4RL's expert reference return (normalized score 100)."""
    iql: IQLDefaults = field(default_factory=IQLDefaults)
    builder: str | None = None
    """The dataset recipe that builds this task's data here (`locomotion`, `metaworld`, `antmaze`), or None."""
    builder_note: str = ""
    """Why there is no builder, where there is none."""
    dataset_kind: str = ""
    """D4RL dataset variant (`medium-replay`, ...) for locomotion, `play` for AntMaze."""
    in_paper: bool = False
    """One of the paper's 13 tasks of Table 1."""
    aliases: tuple[str, ...] = ()

    def normalized_score(self, episode_return: float) -> float:
        """D4RL normalized score in percent: 100 (R - min) / (max - min)."""
        if self.ref_min_score is None or self.ref_max_score is None:
            raise PrefMoEError(f"task {self.name}: no D4RL reference scores (its metric is {self.metric})")
        return 100.0 * (episode_return - self.ref_min_score) / (self.ref_max_score - self.ref_min_score)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["aliases"] = list(self.aliases)
        return out


_D4RL_REF = {
    "halfcheetah": ("HalfCheetah-v5", -280.178953, 12135.0),
    "hopper": ("Hopper-v5", -20.272305, 3234.3),
    "walker2d": ("Walker2d-v5", 1.629008, 4592.3),
}
_LOCOMOTION_KINDS = ("medium-expert", "medium-replay", "medium", "expert", "random")
_PAPER_KINDS = ("medium-expert", "medium-replay")
_METAWORLD = ("button-press", "door-open", "drawer-close", "window-close", "sweep-into")
_ANTMAZE = {"antmaze-medium-play": "AntMaze_Medium-v5", "antmaze-large-play": "AntMaze_Large-v5"}


def _build_registry() -> dict[str, TaskSpec]:
    tasks: list[TaskSpec] = []
    for robot, (env_id, lo, hi) in _D4RL_REF.items():
        for kind in _LOCOMOTION_KINDS:
            name = f"{robot}-{kind}"
            tasks.append(
                TaskSpec(
                    name=name,
                    domain=LOCOMOTION,
                    env_id=env_id,
                    horizon=1000,
                    metric=NORMALIZED_SCORE,
                    ref_min_score=lo,
                    ref_max_score=hi,
                    builder="locomotion",
                    dataset_kind=kind,
                    in_paper=kind in _PAPER_KINDS,
                    aliases=(f"{name}-v2",),
                )
            )
    for name, env_id in _ANTMAZE.items():
        tasks.append(
            TaskSpec(
                name=name,
                domain=ANTMAZE,
                env_id=env_id,
                horizon=1000,
                metric=NORMALIZED_SCORE,
                ref_min_score=0.0,
                ref_max_score=1.0,
                iql=IQLDefaults(
                    expectile=0.9, beta=10.0, reward_transform="minus_one", eval_episodes=100, eval_every=100_000
                ),
                builder="antmaze",
                dataset_kind="play",
                in_paper=True,
                aliases=(f"{name}-v2",),
            )
        )
    for name in _METAWORLD:
        tasks.append(
            TaskSpec(
                name=name,
                domain=METAWORLD,
                env_id=f"{name}-v3",
                horizon=500,
                metric=SUCCESS_RATE,
                builder="metaworld",
                dataset_kind="replay",
                in_paper=True,
                aliases=(f"{name}-v3", f"metaworld-{name}"),
            )
        )
    return {t.name: t for t in tasks}


TASKS: dict[str, TaskSpec] = _build_registry()
_ALIASES: dict[str, str] = {alias: t.name for t in TASKS.values() for alias in t.aliases}


def get_task(name: str) -> TaskSpec:
    """The task of that name or alias; an unknown name raises with the close matches."""
    key = name.strip().lower()
    if key in TASKS:
        return TASKS[key]
    if key in _ALIASES:
        return TASKS[_ALIASES[key]]
    close = close_matches(key, list(TASKS) + list(_ALIASES), n=4, cutoff=0.5)
    hint = f"; did you mean {', '.join(dict.fromkeys(_ALIASES.get(c, c) for c in close))}?" if close else ""
    raise PrefMoEError(f"unknown task {name!r}{hint} (`prefmoe tasks` lists them)")


def tasks_of_env(env_id: str | None) -> list[TaskSpec]:
    """The registered tasks whose environment is `env_id` (case-insensitive; several tasks share one: Hopper-v5 is
    hopper-medium-replay's and hopper-medium-expert's), in registry order; none for None or an unknown id."""
    key = (env_id or "").strip().lower()
    return [t for t in TASKS.values() if key and t.env_id.lower() == key]


def list_tasks(paper_only: bool = False) -> list[TaskSpec]:
    return [t for t in TASKS.values() if t.in_paper or not paper_only]
