"""PreferencePool: labeled pairs of segments of one offline dataset, with annotator identity.

One row per label (a pair may be labeled several times, by different annotators or by the same one twice).
Indices address the dataset's full transition order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

FIRST = 0.0  # the first segment is preferred
SECOND = 1.0  # the second segment is preferred
TIE = 0.5


@dataclass
class PreferencePool:
    start0: np.ndarray  # (M,) int64 start of segment 0 in the full order
    start1: np.ndarray  # (M,) int64 start of segment 1
    label: np.ndarray  # (M,) float32 in {0, 0.5, 1}: 0 = first preferred, 1 = second, 0.5 = tie
    segment_len: int
    annotator: np.ndarray | None = None  # (M,) int64, -1 = unknown
    query_order: np.ndarray | None = None  # (M,) int64, a per-annotator counter
    pair_id: np.ndarray | None = None  # (M,) int64, equal for labels of the same pair
    # optional ground truth (simulated crowds):
    gt_label: np.ndarray | None = None  # (M,) float32 task-reward teacher's label, NaN unknown
    annotator_type: np.ndarray | None = None  # (M,) int64 latent type, -1 unknown
    corrupted: np.ndarray | None = None  # (M,) bool: label was flipped by corruption
    p_second: np.ndarray | None = None  # (M,) float32 simulator's P[label = second | pair], NaN unknown
    metadata: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def n_labels(self) -> int:
        return int(self.label.shape[0])

    def __len__(self) -> int:
        return self.n_labels
