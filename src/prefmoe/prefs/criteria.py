"""Per-domain segment criteria: what a simulated annotator can value in a segment, step by step.

Every criterion is a per-step contribution (B, T) whose sum over the segment is the segment's value of that
criterion, so a myopic annotator can discount the steps. Criterion 0 is always `task`, the dataset's own reward
(the task-reward teacher's signal): every annotator type values it, types differ in the style criteria after it.

Locomotion data without `infos` (the shared files) recovers the forward term of the reward as
reward - healthy reward + ctrl cost (Hopper-v5 / Walker2d-v5: healthy 1 except on the terminating step, ctrl
1e-3 sum a^2; HalfCheetah-v5: ctrl 0.1 sum a^2, no healthy reward). obs[0] is torso height, obs[1] torso angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prefmoe.data.dataset import OfflineDataset
from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD, get_task, tasks_of_env
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.sampling import segment_returns

CRITERIA: dict[str, tuple[str, ...]] = {
    # style criteria are listed in the order types take them up (type 1 values the first, ...): the ones that
    # differ most from the task reward first
    LOCOMOTION: ("task", "energy", "posture", "smoothness", "forward", "alive"),
    METAWORLD: ("task", "success", "time_to_success", "smoothness", "energy"),
    ANTMAZE: ("task", "goal_progress", "reach", "path_efficiency", "smoothness", "energy"),
}

# AntMaze counts the goal as reached within this distance (gymnasium-robotics uses 0.45-0.5).
ANTMAZE_GOAL_RADIUS = 0.5


@dataclass(frozen=True)
class Robot:
    """Reward constants of a MuJoCo v5 locomotion robot, to recover the reward's terms from the data."""

    healthy_reward: float
    ctrl_cost: float
    nominal_height: float
    """Torso height (obs[0]) of the upright initial pose."""


ROBOTS: dict[str, Robot] = {
    "hopper": Robot(healthy_reward=1.0, ctrl_cost=1e-3, nominal_height=1.25),
    "walker2d": Robot(healthy_reward=1.0, ctrl_cost=1e-3, nominal_height=1.25),
    "halfcheetah": Robot(healthy_reward=0.0, ctrl_cost=0.1, nominal_height=0.0),
}


@dataclass(frozen=True)
class SegmentCriteria:
    """Criteria of B segments of T steps."""

    names: tuple[str, ...]
    per_step: np.ndarray  # (B, T, K) float64 per-step contributions; sums over T are the segment values

    @property
    def totals(self) -> np.ndarray:
        """(B, K) undiscounted segment values."""
        return self.per_step.sum(axis=1)

    def discounted(self, gamma: float) -> np.ndarray:
        """(B, K) segment values with step t weighted gamma^(T-1-t) (B-Pref's myopic teacher: late steps count)."""
        t = self.per_step.shape[1]
        w = gamma ** np.arange(t - 1, -1, -1, dtype=np.float64)  # (T,)
        return np.einsum("btk,t->bk", self.per_step, w)


def dataset_domain(dataset: OfflineDataset) -> str:
    """`locomotion`, `metaworld` or `antmaze`, from the dataset's `task`/`domain` metadata or its env id."""
    if dataset.metadata.get("domain") in CRITERIA:
        return str(dataset.metadata["domain"])
    task = dataset.metadata.get("task")
    if task:
        return get_task(str(task)).domain
    same_env = tasks_of_env(dataset.env_id)
    if same_env:
        return same_env[0].domain
    if "antmaze" in (dataset.env_id or "").lower():
        return ANTMAZE
    raise PrefMoEError(
        f"{dataset.source}: cannot tell the domain of env id {dataset.env_id!r} (no `task` metadata); "
        "pass the domain explicitly (locomotion, metaworld or antmaze)"
    )


def locomotion_robot(dataset: OfflineDataset) -> Robot:
    env_id = (dataset.env_id or "").lower()
    task = str(dataset.metadata.get("task") or "").lower()
    for name, robot in ROBOTS.items():
        if env_id.startswith(name) or task.startswith(name):
            return robot
    raise PrefMoEError(
        f"{dataset.source}: no reward constants for env id {dataset.env_id!r}; known robots: {', '.join(ROBOTS)}"
    )


def energy_criterion(actions: np.ndarray) -> np.ndarray:
    """The energy criterion of each step: minus its action's summed square (the last axis), in float64."""
    return -np.square(np.asarray(actions, np.float64)).sum(axis=-1)


def teacher_tie_threshold(domain: str, segment_len: int, per_step: float = 0.05) -> float:
    """Return difference at or below which the task-reward teacher says "equal".

    Uni-RLHF's scripted teacher ties when |dR| <= 10 on MuJoCo at segment length 200 (0.05 per step), scaled here
    to the segment length so shorter segments tie as often; on AntMaze (sparse 0/1 reward) only exact equality ties.
    """
    return 0.0 if domain == ANTMAZE else per_step * segment_len


def teacher_labels(dataset: OfflineDataset, start0: np.ndarray, start1: np.ndarray, segment_len: int,
                   domain: str, tie_per_step: float = 0.05) -> np.ndarray:
    """(M,) float32 task-reward teacher labels: 0 first preferred, 1 second, 0.5 tie."""
    d = segment_returns(dataset, start1, segment_len) - segment_returns(dataset, start0, segment_len)
    thr = teacher_tie_threshold(domain, segment_len, tie_per_step)
    out = np.where(d > 0, 1.0, 0.0)
    out[np.abs(d) <= thr] = 0.5
    return out.astype(np.float32)


def segment_criteria(dataset: OfflineDataset, starts: np.ndarray, segment_len: int,
                     domain: str | None = None) -> SegmentCriteria:
    """The domain's criteria for the segments [start, start + segment_len), vectorized over segments."""
    domain = domain or dataset_domain(dataset)
    if domain not in CRITERIA:
        raise PrefMoEError(f"unknown domain {domain!r}; known: {', '.join(CRITERIA)}")
    idx = np.asarray(starts, dtype=np.int64)[:, None] + np.arange(segment_len)  # (B, T)
    act = dataset.actions[idx].astype(np.float64)  # (B, T, A)
    task = dataset.rewards[idx].astype(np.float64)  # (B, T)
    energy = energy_criterion(act)  # (B, T)
    smooth = np.zeros_like(energy)
    smooth[:, 1:] = -np.linalg.norm(np.diff(act, axis=1), axis=-1)
    if domain == LOCOMOTION:
        cols = _locomotion(dataset, idx, task, act)
        cols = [task, energy, cols[1], smooth, cols[0], cols[2]]
    elif domain == METAWORLD:
        success, time_to = _metaworld(dataset, idx)
        if "task_reward" in dataset.infos:
            task = dataset.infos["task_reward"][idx].astype(np.float64)
        cols = [task, success, time_to, smooth, energy]
    else:
        cols = [task, *_antmaze(dataset, idx), smooth, energy]
    return SegmentCriteria(CRITERIA[domain], np.stack(cols, axis=-1))


def _locomotion(dataset: OfflineDataset, idx: np.ndarray, task: np.ndarray, act: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step forward progress, posture and staying alive, each (B, T)."""
    term = dataset.terminals[idx].astype(np.float64)  # (B, T)
    infos = dataset.infos
    if "reward_forward" in infos:
        forward = infos["reward_forward"][idx].astype(np.float64)
    elif "x_velocity" in infos:
        forward = infos["x_velocity"][idx].astype(np.float64)
    else:
        robot = locomotion_robot(dataset)
        # v5 pays the healthy reward only while healthy; unhealthy data ends the episode with a terminal.
        forward = task - robot.healthy_reward * (1.0 - term) + robot.ctrl_cost * (act**2).sum(axis=-1)
    obs = dataset.observations[idx].astype(np.float64)  # (B, T, obs_dim)
    nominal = locomotion_robot(dataset).nominal_height
    posture = -(np.abs(obs[..., 0] - nominal) + np.abs(obs[..., 1]))
    alive = 1.0 - term
    return forward, posture, alive


def _first_hit(hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, T) one-hot of the first True step of each row (zero rows stay zero), and (B,) its index (T if none)."""
    t = hit.shape[1]
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), t)
    onehot = (np.arange(t)[None, :] == first[:, None]).astype(np.float64)
    return onehot, first


def _metaworld(dataset: OfflineDataset, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if "success" not in dataset.infos:
        raise PrefMoEError(f"{dataset.source}: MetaWorld criteria need 'infos/success', which the file lacks")
    onehot, _ = _first_hit(dataset.infos["success"][idx] > 0.5)
    t = idx.shape[1]
    # time to success as a per-step term: the earlier the first success, the larger (T - t) / T.
    time_to = onehot * (t - np.arange(t))[None, :] / t
    return onehot, time_to


def _antmaze(dataset: OfflineDataset, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if "goal" not in dataset.infos:
        raise PrefMoEError(f"{dataset.source}: AntMaze criteria need 'infos/goal' (the commanded goal), which the "
                           "file lacks")
    goal = dataset.infos["goal"][idx].astype(np.float64)[..., :2]  # (B, T, 2)
    xy0 = dataset.observations[idx].astype(np.float64)[..., :2]
    xy1 = dataset.next_observations[idx].astype(np.float64)[..., :2]
    d0 = np.linalg.norm(xy0 - goal, axis=-1)  # (B, T)
    d1 = np.linalg.norm(xy1 - goal, axis=-1)
    progress = d0 - d1
    reach, _ = _first_hit(d1 <= ANTMAZE_GOAL_RADIUS)
    path = np.linalg.norm(xy1 - xy0, axis=-1).sum(axis=1)  # (B,)
    efficiency = np.zeros_like(progress)
    # net progress per unit of path walked, in [-1, 1], credited once at the segment's end
    efficiency[:, -1] = progress.sum(axis=1) / np.maximum(path, 1e-8)
    return progress, reach, efficiency
