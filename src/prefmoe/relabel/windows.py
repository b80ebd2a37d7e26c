"""Causal sliding windows over episodes: the input a sequence reward model sees when it relabels a transition.

The window of transition t is the last H transitions of its episode ending at t. In an episode's first H - 1 steps
the window is left-padded (mask 0, timestep 0, zero observations and actions) and the real steps keep timesteps
1..n, the timesteps of the first n steps of a training segment that starts at the episode's first step; a full
window has timesteps 1..H. Training segments themselves are never shorter than H (the `window-full` readout reads
only full windows where the episode has H steps).
Offline relabeling (iter_windows) and the online wrapper (pad_window) build the same windows.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError


@dataclass
class WindowBatch:
    targets: np.ndarray  # (B,) transition index each window ends at
    observations: np.ndarray  # (B, H, obs_dim)
    actions: np.ndarray  # (B, H, act_dim)
    timesteps: np.ndarray  # (B, H) int64, 0 at padding
    mask: np.ndarray  # (B, H) bool, True at real steps

    def tensors(self, device: torch.device | str = "cpu") -> tuple[torch.Tensor, ...]:
        """(observations, actions, timesteps, mask) as tensors on `device`: a reward model's forward arguments."""
        return tuple(torch.from_numpy(a).to(device) for a in (self.observations, self.actions, self.timesteps,
                                                                self.mask))


def window_indices(targets: np.ndarray, episode_start: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(idx (B, H) clipped into the episode, mask (B, H)) for windows ending at `targets`."""
    idx = targets[:, None] - (horizon - 1) + np.arange(horizon)[None, :]  # (B, H)
    mask = idx >= episode_start[:, None]
    return np.where(mask, idx, targets[:, None]), mask


def iter_windows(dataset: OfflineDataset, horizon: int, batch_size: int = 1024,
                 targets: np.ndarray | None = None) -> Iterator[WindowBatch]:
    """Batches of windows ending at `targets` (default: every transition), in that order, streamed: memory is
    O(batch_size * H) on top of the dataset, flat in dataset size."""
    if horizon < 1 or batch_size < 1:
        raise PrefMoEError(f"window horizon and batch size must be positive, got {horizon} and {batch_size}")
    starts_of = dataset.episode_starts[dataset.episode_index()]  # (N,) episode start per transition
    all_targets = np.arange(dataset.n_transitions) if targets is None else np.asarray(targets, dtype=np.int64)
    for lo in range(0, all_targets.size, batch_size):
        tgt = all_targets[lo : lo + batch_size]
        idx, mask = window_indices(tgt, starts_of[tgt], horizon)
        timesteps = np.cumsum(mask, axis=1) * mask
        obs = dataset.observations[idx]
        act = dataset.actions[idx]
        obs[~mask] = 0.0
        act[~mask] = 0.0
        yield WindowBatch(tgt, obs, act, timesteps.astype(np.int64), mask)


def stride_targets(dataset: OfflineDataset, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """(ends (W,), counts (W,)): windows ending every `stride` steps of each episode and at its last step; window w
    supplies the rewards of the `counts[w]` transitions ending at `ends[w]` (stride 1: every transition, count 1)."""
    if stride < 1:
        raise PrefMoEError(f"stride must be positive, got {stride}")
    ends, counts = [], []
    for start, length in zip(dataset.episode_starts, dataset.episode_lengths, strict=True):
        e = np.arange(stride - 1, length, stride)
        if e.size == 0 or e[-1] != length - 1:
            e = np.append(e, length - 1)
        ends.append(start + e)
        counts.append(np.diff(e, prepend=-1))
    return np.concatenate(ends).astype(np.int64), np.concatenate(counts).astype(np.int64)


def pad_window(observations: np.ndarray, actions: np.ndarray, horizon: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One window from an episode's last n <= H transitions (n, obs_dim), (n, act_dim): left-padded to H as
    iter_windows pads it -> (observations (1, H, obs_dim), actions (1, H, act_dim), timesteps (1, H), mask (1, H))."""
    n = observations.shape[0]
    if not 1 <= n <= horizon:
        raise PrefMoEError(f"a window holds 1..{horizon} transitions, got {n}")
    obs = np.zeros((1, horizon, observations.shape[1]), dtype=np.float32)
    act = np.zeros((1, horizon, actions.shape[1]), dtype=np.float32)
    obs[0, horizon - n :] = observations
    act[0, horizon - n :] = actions
    mask = np.zeros((1, horizon), dtype=bool)
    mask[0, horizon - n :] = True
    timesteps = (np.cumsum(mask, axis=1) * mask).astype(np.int64)
    return obs, act, timesteps, mask
