"""What a dataset holds: sizes, return and episode statistics, task scores and the recipe that built it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import json_default
from prefmoe.data.locate import parse_cache_name
from prefmoe.envs.tasks import ANTMAZE, METAWORLD, NORMALIZED_SCORE, SUCCESS_RATE, TaskSpec, get_task, tasks_of_env
from prefmoe.errors import PrefMoEError

# Metadata keys the dataset builders write (../shared/data/README.md), surfaced at the top level.
RECIPE_KEYS = ("recipe", "recipe_id", "behaviour_algorithm", "gymnasium_version", "seed")


def infer_task(dataset: OfflineDataset) -> TaskSpec | None:
    """The dataset's task from metadata["task"], else its file name (plain or cache-keyed), else its env id."""
    candidates: list[str] = []
    if dataset.metadata.get("task"):
        candidates.append(str(dataset.metadata["task"]))
    stem = Path(dataset.source).name.removesuffix(".hdf5").removesuffix(".h5")
    parsed = parse_cache_name(Path(dataset.source).name)
    candidates.append(parsed[0] if parsed else stem)
    if dataset.env_id:
        candidates.append(dataset.env_id)  # MetaWorld env ids (`button-press-v3`) are aliases
    for name in candidates:
        try:
            return get_task(name)
        except PrefMoEError:
            continue
    return None


def behaviour_metric(summary: dict[str, Any]) -> str:
    """The metric `behaviour_score` reads from a summary: SUCCESS_RATE where the data has one (MetaWorld, AntMaze),
    else NORMALIZED_SCORE."""
    return SUCCESS_RATE if summary.get("success_rate") is not None else NORMALIZED_SCORE


def behaviour_score(summary: dict[str, Any]) -> float | None:
    """The behaviour data's score in a summary (`summarize`) on the policy's scale, in its `behaviour_metric`: the
    success rate in percent, else the mean normalized score; None with neither."""
    if behaviour_metric(summary) == SUCCESS_RATE:
        return 100.0 * float(summary["success_rate"])
    if summary.get("normalized_score_mean") is not None:
        return float(summary["normalized_score_mean"])
    return None


def _scoring_task(dataset: OfflineDataset) -> TaskSpec | None:
    """A task of the same environment, whose D4RL reference scores apply although its dataset kind is unknown."""
    same_env = tasks_of_env(dataset.env_id)
    return same_env[0] if same_env else None


def summarize(dataset: OfflineDataset, task: TaskSpec | None = None) -> dict[str, Any]:
    """A JSON-ready summary of `dataset` (task inferred when not given; see `infer_task`).

    Returns are per episode; `terminal_fraction` is the fraction of episodes that end in a true termination;
    normalized scores (D4RL tasks) are the episodes' returns on D4RL's 0-100 scale (AntMaze: 100 for an episode
    that reaches the goal); `success_rate` (MetaWorld, AntMaze) is the fraction of episodes with `infos/success`
    > 0 at any step.
    """
    task = task or infer_task(dataset)
    scoring = task or _scoring_task(dataset)
    returns = dataset.episode_returns()  # (E,)
    lengths = dataset.episode_lengths  # (E,)
    ends = dataset.episode_ends - 1
    out: dict[str, Any] = {
        "source": dataset.source,
        "task": task.name if task else None,
        "domain": scoring.domain if scoring else None,
        "metric": scoring.metric if scoring else None,
        "env_id": dataset.env_id or (scoring.env_id if scoring else None),
        "fingerprint": dataset.fingerprint(),
        "n_transitions": dataset.n_transitions,
        "n_episodes": dataset.n_episodes,
        "obs_dim": dataset.obs_dim,
        "act_dim": dataset.act_dim,
        "reward_mean": float(dataset.rewards.mean()),
        "reward_std": float(dataset.rewards.std()),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "return_min": float(returns.min()),
        "return_max": float(returns.max()),
        "episode_length_mean": float(lengths.mean()),
        "episode_length_min": int(lengths.min()),
        "episode_length_max": int(lengths.max()),
        "n_terminals": int(dataset.terminals.sum()),
        "n_terminals_run_on": int(dataset.terminals.sum() - dataset.terminals[ends].sum()),  # inside episodes
        "n_timeouts": int(dataset.timeouts.sum()),
        "terminal_fraction": float(dataset.terminals[ends].mean()),
        "normalized_score_mean": None,
        "normalized_score_min": None,
        "normalized_score_max": None,
        "success_rate": None,
        "infos": sorted(dataset.infos),
    }
    reached = None
    if "success" in dataset.infos and (scoring is None or scoring.domain in (METAWORLD, ANTMAZE)):
        reached = dataset.episode_successes()  # (E,)
        out["success_rate"] = float(reached.mean())
        out["n_successful_episodes"] = int(reached.sum())
    if scoring is not None and scoring.metric == NORMALIZED_SCORE and scoring.ref_max_score is not None:
        if scoring.domain == ANTMAZE:
            # D4RL scores an AntMaze episode 100 if it reaches the goal (its evaluation ends there), so a data
            # episode that lingers at the goal for many steps still scores 100, not 100 x its return.
            scores = 100.0 * (reached if reached is not None else returns > 0).astype(np.float64)
        else:
            scores = np.array([scoring.normalized_score(r) for r in returns])
        out.update(normalized_score_mean=float(scores.mean()), normalized_score_min=float(scores.min()),
                   normalized_score_max=float(scores.max()))
    for key in RECIPE_KEYS:
        out[key] = dataset.metadata.get(key)
    out["metadata"] = json.loads(json.dumps(dataset.metadata, default=json_default))
    return out
