"""Relabel every transition of an offline dataset with a trained reward model.

Markovian models score each (s, a) on its own. A sequence model sees causal windows of H transitions (H = its
training segment length, see windows.py), and a *readout* says how a window's outputs become one reward per
transition. Bradley-Terry training on segment scores identifies a segment's score (up to a constant), not how that
score is split among its positions: a per-position offset of r_t cancels in every preference, so an output read at
one position carries an offset the data never pinned down. The readouts (`READOUTS`):

- `last`: the per-step output at the last position of the window ending at t (RewardModel.last_step_rewards); exact
  and causal, one window per transition. The offset of the last position is whatever training left there.
- `tiled`: each episode cut into consecutive windows of H steps with timesteps 1..H from its first step, as training
  segments are; every position gives its own output. An episode's remainder (its last L mod H steps) is read from
  the last H steps of the episode (the final full window, overlapping the one before it), so each of those steps
  also sits in a full, training-like window; an episode shorter than H is one short window with timesteps 1..L.
- `window`: the trained quantity itself, r_t = score(window ending at t) / n, n = the window's real steps (H, except
  in an episode's first H - 1 steps, whose shorter windows are left-padded, windows.py). A moving average of the
  learned per-step reward over the last H steps; from an episode's H-th step on its only free constant is the
  segment score's, one number for every t.
- `window-full`: `window` in which no window is shorter than the episode allows: each of an episode's first H - 1
  steps takes the score of its first full window (steps 1..H) over H, so every transition's reward is a full,
  training-like window's score over H and carries the one constant of the segment score. Training segments are
  always H real steps inside an episode (`prefs.sampling`), so `window`'s shorter start windows are inputs the model
  never saw, and their score over n carries the mean of the first n positions' free offsets, which differs with n
  (on the readout sweep's relabeled files the rewards' mean z-score at an episode's first step ranges from -14 to
  +20, the true reward's over its first five steps from -0.7 to -2.9: benchmarks/readout_start_offsets.py). An
  episode shorter than H is one short window, as in `tiled`.
- `covering`: the mean over every window covering t (those ending at t .. t + H - 1 inside the episode) of that
  window's output at t's position; the position offsets average into one constant, and each output keeps its own
  position's content. One window per transition, as `last`.

`stride` S > 1 (with `last` only) is an older opt-in approximation: one window every S steps supplies the rewards
of its last S positions (S = H is `tiled`); its positions mix offsets, as `tiled` does.

Which readout a model is read with where none is named is its class's `default_readout` (RewardModel), set from
what the readout sweep measured (docs/results/readout-cpu/, 2026-12-25: PT, PrefMMT and PrefMoE on button-press,
window-close and halfcheetah-medium-replay, seeds 0-2, IQL at the cpu preset). `window` had the best mean score over
the (task, model) pairs (43.8, `tiled` 38.8, `last` 32.5), so it is the default of every sequence model (PrefMMT,
PrefMoE and their variants, prefmoe-annotator) but PT, which keeps `last`: on its 9 matched runs `last` scored 16.0
points above `window` (95% bootstrap interval +3.2 to +34.0). Runs made before then read every model with `last`;
their records say which readout they used. `stride` > 1 approximates `last` and needs it named.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from prefmoe import __version__
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.summary import infer_task
from prefmoe.errors import PrefMoEError, unknown_name
from prefmoe.models.base import RewardModel
from prefmoe.relabel.windows import iter_windows, stride_targets
from prefmoe.training.metrics import spearman

TRUE_REWARD = "true_reward"  # infos key the relabeled file keeps the dataset's own rewards under
READOUTS = ("last", "tiled", "window", "window-full", "covering")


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


def model_readout(model: RewardModel, readout: str | None) -> str:
    """`readout`, or where it is None the one the model's class is read with (`default_readout`)."""
    return type(model).default_readout if readout is None else readout


def readout_name(model: RewardModel, readout: str | None) -> str:
    """How a relabel of `model` reads its rewards, by the name its provenance records: `markovian` for a Markovian
    model (one transition each, whatever `readout` says), else `model_readout`."""
    return "markovian" if model.markovian else model_readout(model, readout)


def check_dims(model: RewardModel, dataset: OfflineDataset) -> None:
    """Raise unless the dataset's observations and actions have the sizes the model was built for."""
    if model.obs_dim != dataset.obs_dim or model.act_dim != dataset.act_dim:
        raise PrefMoEError(f"{dataset.source}: observations/actions of {dataset.obs_dim}/{dataset.act_dim} dims, "
                           f"the reward model expects {model.obs_dim}/{model.act_dim} (a dataset of another task?)")


@torch.inference_mode()
def relabel_rewards(model: RewardModel, dataset: OfflineDataset, horizon: int, batch_size: int = 256,
                    stride: int = 1, progress: Progress | None = None, readout: str | None = None
                    ) -> np.ndarray:
    """(N,) learned reward of every transition, in the dataset's order; `batch_size` windows per forward.

    `readout` is one of READOUTS (module docstring; None: the model's `default_readout`); `stride` S > 1 applies to
    `last` only. A Markovian model is scored per transition (its windows are one step; readout and stride do not
    apply).
    """
    check_dims(model, dataset)
    readout = model_readout(model, readout)
    if horizon < 1:
        raise PrefMoEError(f"relabel horizon must be positive, got {horizon}")
    if readout not in READOUTS:
        raise unknown_name("readout", readout, READOUTS)
    if stride < 1 or stride > horizon:
        raise PrefMoEError(f"stride must be in 1..{horizon} (the window length), got {stride}")
    if stride > 1 and readout != "last":
        raise PrefMoEError(f"stride {stride} applies to the `last` readout only, not to {readout!r}")
    model.eval()
    device = next(model.parameters()).device
    out = np.empty(dataset.n_transitions, dtype=np.float32)
    if model.markovian:
        # one-step windows; as many steps per forward as a batch of full windows holds
        horizon, readout, stride, batch_size = 1, "last", 1, batch_size * horizon
    if readout == "tiled":
        readout, stride = "last", horizon
    if readout == "last" and stride == 1:
        for wb in iter_windows(dataset, horizon, batch_size=batch_size):
            out[wb.targets] = model.last_step_rewards(*wb.tensors(device)).float().cpu().numpy()
            if progress is not None:
                progress.update(wb.targets.size)
        return out
    if readout in ("window", "window-full"):
        ends = full_window_ends(dataset, horizon) if readout == "window-full" else None
        targets = None if ends is None else np.unique(ends)  # window-full scores only the windows it reads
        for wb in iter_windows(dataset, horizon, batch_size=batch_size, targets=targets):
            score = model(*wb.tensors(device)).score.float().cpu().numpy()  # (B,)
            out[wb.targets] = score / wb.mask.sum(axis=1)
            if progress is not None:
                progress.update(wb.targets.size)
        if ends is None:
            return out
        if progress is not None:  # an episode's first steps take a window scored above
            progress.update(dataset.n_transitions - targets.size)
        return out[ends]
    if readout == "covering":
        return _covering(model, dataset, horizon, batch_size, device, progress)
    return _strided(model, dataset, horizon, batch_size, stride, device, progress, out)


def full_window_ends(dataset: OfflineDataset, horizon: int) -> np.ndarray:
    """(N,) the transition whose trailing window `window-full` reads for each transition: itself from an episode's
    H-th step on, the episode's H-th step before it (its first full window), the last step in an episode shorter
    than H."""
    episode = dataset.episode_index()
    first_full = dataset.episode_starts[episode] + np.minimum(dataset.episode_lengths[episode], horizon) - 1
    return np.maximum(np.arange(dataset.n_transitions), first_full)


def _strided(model: RewardModel, dataset: OfflineDataset, horizon: int, batch_size: int, stride: int,
             device: torch.device, progress: Progress | None, out: np.ndarray) -> np.ndarray:
    """One window per `stride` steps (and one at each episode's end) gives the rewards of its last positions."""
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


def _covering(model: RewardModel, dataset: OfflineDataset, horizon: int, batch_size: int, device: torch.device,
              progress: Progress | None) -> np.ndarray:
    """Mean over the windows covering each transition of their output at its position."""
    total = np.zeros(dataset.n_transitions, dtype=np.float64)
    count = np.zeros(dataset.n_transitions, dtype=np.int64)
    for wb in iter_windows(dataset, horizon, batch_size=batch_size):
        r = model(*wb.tensors(device)).rewards.float().cpu().numpy()  # (B, H), 0 at padding
        idx = wb.targets[:, None] - (horizon - 1) + np.arange(horizon)[None, :]  # (B, H) transition per position
        np.add.at(total, idx[wb.mask], r[wb.mask])
        np.add.at(count, idx[wb.mask], 1)
        if progress is not None:
            progress.update(wb.targets.size)
    return (total / count).astype(np.float32)  # every transition is covered by its own window at least


def true_rewards(dataset: OfflineDataset) -> np.ndarray | None:
    """The task's own rewards: `infos/true_reward` of a relabeled file, else the dataset's rewards; None when they
    carry no information (constant, e.g. a reward-free dataset)."""
    r = dataset.infos.get(TRUE_REWARD, dataset.rewards)
    r = np.asarray(r, dtype=np.float64)
    return None if np.ptp(r) == 0 else r


def tiled_segment_returns(dataset: OfflineDataset, rewards: np.ndarray, horizon: int) -> np.ndarray:
    """(S,) sums of `rewards` over each episode's consecutive full segments of `horizon` steps from its first step
    (training-length segments; an episode's remainder shorter than `horizon` is left out)."""
    position = dataset.step_in_episode()
    episode = dataset.episode_index()
    full = position < (dataset.episode_lengths // horizon * horizon)[episode]
    block, episode = position[full] // horizon, episode[full]
    segment = np.cumsum(np.r_[True, (np.diff(episode) != 0) | (np.diff(block) != 0)]) - 1
    return np.bincount(segment, weights=np.asarray(rewards, dtype=np.float64)[full]) if full.any() else np.empty(0)


def relabel_fidelity(dataset: OfflineDataset, learned: np.ndarray, reference: np.ndarray | None = None,
                     horizon: int | None = None) -> dict[str, float | None]:
    """Spearman correlation of `learned` per-step rewards vs `reference` (default: the true rewards), of the episode
    returns and, given `horizon`, of the returns over training-length segments (`tiled_segment_returns`: what the
    preferences compared); None where undefined (constant rewards, fewer than 3 episodes or segments)."""
    ref = true_rewards(dataset) if reference is None else np.asarray(reference, dtype=np.float64)
    if ref is None:
        fidelity: dict[str, float | None] = {"spearman_step": None, "spearman_return": None}
        if horizon is not None:
            fidelity["spearman_segment"] = None
        return fidelity
    learned = np.asarray(learned, dtype=np.float64)
    fidelity = {
        "spearman_step": spearman(learned, ref),
        "spearman_return": spearman(dataset.episode_returns(learned), dataset.episode_returns(ref)),
    }
    if horizon is not None:
        fidelity["spearman_segment"] = spearman(tiled_segment_returns(dataset, learned, horizon),
                                                tiled_segment_returns(dataset, ref, horizon))
    return fidelity


def _task_name(dataset: OfflineDataset) -> str | None:
    """The task a dataset is of (`data.summary.infer_task`), kept in the relabeled file's metadata (its new name no
    longer tells it)."""
    task = infer_task(dataset)
    return None if task is None else task.name


def relabel_dataset(model: RewardModel, config: dict[str, Any], dataset: OfflineDataset,
                    run_dir: str | Path | None = None, batch_size: int = 256, stride: int = 1,
                    progress: Progress | None = None, readout: str | None = None,
                    checkpoint_sha256: str | None = None) -> OfflineDataset:
    """`dataset` with the learned rewards of `model` (config: its run's config.json) read out by `readout` (None:
    the model's `default_readout`), the true rewards kept in `infos/true_reward`, and metadata `relabel` =
    provenance (the readout used, by name) and fidelity (and `task`, where it can be told).

    `checkpoint_sha256`: the content digest of the checkpoint `model` was loaded from
    (`prefmoe.checkpoint.checkpoint_digest`, read before loading it), kept in the provenance. The config hash names
    the run, the digest its weights: a run trained again (on another machine, its checkpoints not kept) has the same
    config and other weights.

    A model that holds several rewards relabels with its chosen one (`model.choose_reward`), named in `reward`, its
    weights over the model's experts in `reward_weights`."""
    horizon = relabel_horizon(config)
    readout = model_readout(model, readout)
    learned = relabel_rewards(model, dataset, horizon, batch_size=batch_size, stride=stride, progress=progress,
                              readout=readout)
    truth = dataset.infos.get(TRUE_REWARD, dataset.rewards)
    provenance: dict[str, Any] = {
        "run_dir": None if run_dir is None else str(run_dir),
        "model": config.get("model", type(model).__name__),
        "config_hash": config_hash(config),
        "checkpoint_sha256": checkpoint_sha256,
        "horizon": 1 if model.markovian else horizon,
        "stride": 1 if model.markovian else stride,
        "readout": readout_name(model, readout),
        "exact": model.markovian or (stride == 1 and readout not in ("tiled", "window-full")),
        "dataset": str(dataset.source),
        "dataset_fingerprint": dataset.fingerprint(),
        "trained_on_fingerprint": config.get("dataset_fingerprint"),
        "prefmoe_version": __version__,
        "fidelity": relabel_fidelity(dataset, learned, horizon=horizon),
    }
    if model.reward_choice is not None:
        provenance["reward"] = model.reward_choice
    weights = model.reward_weights()
    if weights is not None:  # which experts the chosen reward reads (the majority's one-hot, say)
        provenance["reward_weights"] = [round(float(w), 6) for w in weights.detach().cpu()]
    metadata: dict[str, Any] = {"relabel": provenance}
    task = _task_name(dataset)
    if task is not None:
        metadata["task"] = task
    out = dataset.with_rewards(learned, metadata)
    out.infos[TRUE_REWARD] = np.asarray(truth, dtype=np.float32)
    return out
