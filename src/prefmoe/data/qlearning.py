"""D4RL's `qlearning_dataset` order: the index space of the crowd label files (Uni-RLHF).

D4RL's `qlearning_dataset(env, dataset)` loops `for i in range(N - 1)`, takes `observations[i + 1]` as the next
observation, and with the default `terminate_on_end=False` skips every transition whose `timeouts[i]` is set
(the final time-limit step of an episode, even if `terminals[i]` is also set). The last transition of the file
is never included. Row j of that view is row `qlearning_indices(ds)[j]` of the full dataset.
"""

from __future__ import annotations

import numpy as np

from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError


def qlearning_indices(dataset: OfflineDataset, terminate_on_end: bool = False) -> np.ndarray:
    """(M,) full-order index of each row of D4RL's qlearning view, increasing."""
    n = dataset.n_transitions
    keep = np.ones(n - 1, dtype=bool) if terminate_on_end else ~dataset.timeouts[: n - 1]
    return np.flatnonzero(keep).astype(np.int64)


def full_from_qlearning(dataset: OfflineDataset, q_starts: np.ndarray, length: int | None = None,
                        what: str = "segment") -> np.ndarray:
    """Map qlearning-order start indices to full-order ones.

    With `length`, also require that each segment's `length` qlearning rows are consecutive rows of the full
    dataset, i.e. the segment skips no dropped timeout step (it would span two episodes otherwise). A segment
    can still run past a terminal that ends an episode; `dataset.check_segments(starts, length)` rejects those.
    """
    idx = qlearning_indices(dataset)
    q = np.asarray(q_starts, dtype=np.int64).reshape(-1)
    last = q if length is None else q + length - 1
    bad = (q < 0) | (last >= idx.size)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        span = "" if length is None else f" with length {length}"
        raise PrefMoEError(
            f"{dataset.source}: {what} {i} starts at qlearning index {int(q[i])}{span}, outside the qlearning "
            f"view's {idx.size} rows"
        )
    starts = idx[q]
    if length is not None:
        gaps = idx[last] - starts != length - 1
        if gaps.any():
            i = int(np.flatnonzero(gaps)[0])
            raise PrefMoEError(
                f"{dataset.source}: {what} {i} (qlearning rows {int(q[i])}..{int(last[i])}) skips a dropped "
                f"timeout transition, so it crosses an episode end"
            )
    return starts


def qlearning_contiguous(dataset: OfflineDataset, q_starts: np.ndarray, length: int) -> np.ndarray:
    """(B,) whether each in-range qlearning segment covers `length` consecutive full-order rows.

    False also for segments that run past the qlearning view; use it to drop pairs before `full_from_qlearning`.
    """
    idx = qlearning_indices(dataset)
    q = np.asarray(q_starts, dtype=np.int64).reshape(-1)
    last = q + length - 1
    inside = (q >= 0) & (last < idx.size)
    out = np.zeros(q.shape, dtype=bool)
    out[inside] = idx[last[inside]] - idx[q[inside]] == length - 1
    return out


def qlearning_arrays(dataset: OfflineDataset) -> dict[str, np.ndarray]:
    """The arrays D4RL's `qlearning_dataset` returns (next observations taken from the next row, as D4RL does)."""
    idx = qlearning_indices(dataset)
    return {
        "observations": dataset.observations[idx],
        "actions": dataset.actions[idx],
        "next_observations": dataset.observations[idx + 1],
        "rewards": dataset.rewards[idx],
        "terminals": dataset.terminals[idx],
    }
