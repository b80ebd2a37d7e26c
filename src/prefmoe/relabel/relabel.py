"""Relabel every transition of an offline dataset with a trained reward model.

Markovian models score each (s, a) on its own. Sequence models score the causal window of the last H transitions
ending at each transition (see windows.py) and the transition's reward is the per-step output at the window's last
position (RewardModel.last_step_rewards); PrefMoE evaluates its router once per window.

`stride` S > 1 is an opt-in approximation: one window every S steps supplies the rewards of its last S positions.
Their outputs stay causal, but the S - 1 earlier positions see up to S - 1 fewer steps of context, at shifted
timesteps, than their own window would give (and PrefMoE's gates come from a window reaching S - 1 steps past
them). It does S times fewer window evaluations; its fidelity against the exact relabel is measured, not assumed.
It is poor in practice: preferences between equal-length segments cannot identify a per-position offset of r_t (it
cancels in the Bradley-Terry difference), so outputs read at different window positions carry different arbitrary
offsets, which the exact relabel (always the last position) never mixes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from scipy.stats import spearmanr

from prefmoe import __version__
from prefmoe.data.dataset import OfflineDataset
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.models.base import RewardModel
from prefmoe.relabel.windows import iter_windows, stride_targets

TRUE_REWARD = "true_reward"  # infos key the relabeled file keeps the dataset's own rewards under


class Progress(Protocol):
    def update(self, n: int) -> Any: ...


def relabel_horizon(config: dict[str, Any]) -> int:
    """H of a reward-model run: its training segment length (the pool's), else its timestep embedding's size."""
    value = config.get("segment_len") or config.get("model_config", {}).get("max_timestep")
    if not value or int(value) < 1:
        raise PrefMoEError("the run config names neither segment_len nor model_config.max_timestep")
    return int(value)


def config_hash(config: dict[str, Any]) -> str:
    """Short hash of a run's resolved config, to tell which model relabeled a file."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def check_dims(model: RewardModel, dataset: OfflineDataset) -> None:
    """Raise unless the dataset's observations and actions have the sizes the model was built for."""
    if model.obs_dim != dataset.obs_dim or model.act_dim != dataset.act_dim:
        raise PrefMoEError(f"{dataset.source}: observations/actions of {dataset.obs_dim}/{dataset.act_dim} dims, "
                           f"the reward model expects {model.obs_dim}/{model.act_dim} (a dataset of another task?)")


@torch.inference_mode()
def relabel_rewards(model: RewardModel, dataset: OfflineDataset, horizon: int, batch_size: int = 256,
                    stride: int = 1, progress: Progress | None = None) -> np.ndarray:
    """(N,) learned reward of every transition, in the dataset's order; `batch_size` windows per forward.

    stride 1 (default) is exact; stride S > 1 takes the last S per-step outputs of one window per S steps. A
    Markovian model is scored per transition (its windows are one step; stride does not apply).
    """
    check_dims(model, dataset)
    if horizon < 1:
        raise PrefMoEError(f"relabel horizon must be positive, got {horizon}")
    if stride < 1 or stride > horizon:
        raise PrefMoEError(f"stride must be in 1..{horizon} (the window length), got {stride}")
    model.eval()
    device = next(model.parameters()).device
    out = np.empty(dataset.n_transitions, dtype=np.float32)
    if model.markovian:
        # one-step windows; as many steps per forward as a batch of full windows holds
        horizon, stride, batch_size = 1, 1, batch_size * horizon
    if stride == 1:
        for wb in iter_windows(dataset, horizon, batch_size=batch_size):
            out[wb.targets] = model.last_step_rewards(*wb.tensors(device)).float().cpu().numpy()
            if progress is not None:
                progress.update(wb.targets.size)
        return out
    ends, counts = stride_targets(dataset, stride)
    offset = np.arange(stride)  # position j of the window's last S covers transition end - (S - 1) + j
    lo = 0
    for wb in iter_windows(dataset, horizon, batch_size=batch_size, targets=ends):
        c = counts[lo : lo + wb.targets.size]
        lo += wb.targets.size
        r = model(*wb.tensors(device)).rewards[:, -stride:].float().cpu().numpy()  # (B, S)
        take = offset[None, :] >= stride - c[:, None]  # (B, S) positions inside this window's share
        idx = wb.targets[:, None] - (stride - 1) + offset[None, :]
        out[idx[take]] = r[take]
        if progress is not None:
            progress.update(int(c.sum()))
    return out


def true_rewards(dataset: OfflineDataset) -> np.ndarray | None:
    """The task's own rewards: `infos/true_reward` of a relabeled file, else the dataset's rewards; None when they
    carry no information (constant, e.g. a reward-free dataset)."""
    r = dataset.infos.get(TRUE_REWARD, dataset.rewards)
    r = np.asarray(r, dtype=np.float64)
    return None if np.ptp(r) == 0 else r


def spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman rank correlation, None where undefined (fewer than 3 values, or one side constant)."""
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(spearmanr(a, b).statistic)


def relabel_fidelity(dataset: OfflineDataset, learned: np.ndarray, reference: np.ndarray | None = None
                     ) -> dict[str, float | None]:
    """Spearman correlation of `learned` per-step rewards vs `reference` (default: the true rewards) and of the
    episode returns; None where undefined (constant rewards, fewer than 3 episodes)."""
    ref = true_rewards(dataset) if reference is None else np.asarray(reference, dtype=np.float64)
    if ref is None:
        return {"spearman_step": None, "spearman_return": None}
    return {
        "spearman_step": spearman(np.asarray(learned, dtype=np.float64), ref),
        "spearman_return": spearman(dataset.episode_returns(learned), dataset.episode_returns(ref)),
    }


def _task_name(dataset: OfflineDataset) -> str | None:
    """The task a dataset is of, kept in the relabeled file's metadata (its new name no longer tells it)."""
    for name in (dataset.metadata.get("task"), Path(dataset.source).stem):
        if name:
            try:
                return get_task(str(name)).name
            except PrefMoEError:
                pass
    return None


def relabel_dataset(model: RewardModel, config: dict[str, Any], dataset: OfflineDataset,
                    run_dir: str | Path | None = None, batch_size: int = 256, stride: int = 1,
                    progress: Progress | None = None) -> OfflineDataset:
    """`dataset` with the learned rewards of `model` (config: its run's config.json), the true rewards kept in
    `infos/true_reward`, and metadata `relabel` = provenance and fidelity (and `task`, where it can be told).

    A model that holds several rewards relabels with its chosen one (`model.choose_reward`), named in `reward`."""
    horizon = relabel_horizon(config)
    learned = relabel_rewards(model, dataset, horizon, batch_size=batch_size, stride=stride, progress=progress)
    truth = dataset.infos.get(TRUE_REWARD, dataset.rewards)
    provenance: dict[str, Any] = {
        "run_dir": None if run_dir is None else str(run_dir),
        "model": config.get("model", type(model).__name__),
        "config_hash": config_hash(config),
        "horizon": 1 if model.markovian else horizon,
        "stride": 1 if model.markovian else stride,
        "exact": model.markovian or stride == 1,
        "dataset": str(dataset.source),
        "dataset_fingerprint": dataset.fingerprint(),
        "trained_on_fingerprint": config.get("dataset_fingerprint"),
        "prefmoe_version": __version__,
        "fidelity": relabel_fidelity(dataset, learned),
    }
    if model.reward_choice is not None:
        provenance["reward"] = model.reward_choice
    metadata: dict[str, Any] = {"relabel": provenance}
    task = _task_name(dataset)
    if task is not None:
        metadata["task"] = task
    out = dataset.with_rewards(learned, metadata)
    out.infos[TRUE_REWARD] = np.asarray(truth, dtype=np.float32)
    return out
