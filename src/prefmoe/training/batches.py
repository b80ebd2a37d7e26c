"""Pair batches: the pool's segments gathered once into tensors, then indexed per mini-batch."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import PreferencePool


@dataclass
class SegmentBatch:
    """The model inputs of 2B segments: the B first segments, then the B second segments."""

    observations: torch.Tensor  # (2B, T, obs_dim)
    actions: torch.Tensor  # (2B, T, act_dim)
    timesteps: torch.Tensor  # (2B, T) long, 1..T
    mask: torch.Tensor  # (2B, T) bool
    annotators: torch.Tensor | None = None  # (B,) long annotator id of each label (-1 unknown); pairs only


class SegmentBank:
    """Every distinct segment of a pool as one tensor per field, on the training device.

    Pools reuse segments (a pair labeled by several annotators), so each distinct start is gathered once;
    `first[i]` and `second[i]` index the bank rows of label i, `annotators[i]` is its annotator id (-1 unknown).
    """

    def __init__(self, dataset: OfflineDataset, pool: PreferencePool, device: torch.device | str = "cpu") -> None:
        length = int(pool.segment_len)
        start0 = np.asarray(pool.start0, dtype=np.int64)
        start1 = np.asarray(pool.start1, dtype=np.int64)
        if start0.shape != start1.shape or start0.shape != np.shape(pool.label):
            raise PrefMoEError(f"{pool.source}: start0, start1 and label must have one row per label")
        dataset.check_segments(np.concatenate([start0, start1]), length, what=f"{pool.source} segment")
        starts, inverse = np.unique(np.concatenate([start0, start1]), return_inverse=True)
        seg = dataset.segments(starts, length, fields=("observations", "actions", "rewards"))
        self.segment_len = length
        self.starts = starts  # (U,)
        self.returns = seg["rewards"].astype(np.float64).sum(axis=1)  # (U,) true segment return
        self.observations = torch.as_tensor(seg["observations"], device=device)  # (U, T, obs_dim)
        self.actions = torch.as_tensor(seg["actions"], device=device)  # (U, T, act_dim)
        self.timesteps = torch.as_tensor(seg["timesteps"], dtype=torch.long, device=device)  # (U, T)
        m = start0.shape[0]
        self.first = torch.as_tensor(inverse[:m], dtype=torch.long, device=device)  # (M,)
        self.second = torch.as_tensor(inverse[m:], dtype=torch.long, device=device)  # (M,)
        self.annotators = torch.as_tensor(pool.annotators(), dtype=torch.long, device=device)  # (M,)

    def without_annotators(self) -> SegmentBank:
        """The same bank with every label's annotator unknown (-1): what an annotator-blind prediction sees."""
        blind = copy.copy(self)
        blind.annotators = torch.full_like(self.annotators, -1)
        return blind

    @property
    def device(self) -> torch.device:
        return self.observations.device

    def segments(self, rows: torch.Tensor) -> SegmentBatch:
        """The segments at bank `rows` (any order)."""
        return SegmentBatch(
            observations=self.observations[rows],
            actions=self.actions[rows],
            timesteps=self.timesteps[rows],
            mask=torch.ones(self.timesteps[rows].shape, dtype=torch.bool, device=self.device),
        )

    def pairs(self, labels_idx: torch.Tensor) -> SegmentBatch:
        """The 2B segments of labels `labels_idx` (B,): first segments, then second segments."""
        labels_idx = labels_idx.to(self.device)
        batch = self.segments(torch.cat([self.first[labels_idx], self.second[labels_idx]]))
        batch.annotators = self.annotators[labels_idx]
        return batch
