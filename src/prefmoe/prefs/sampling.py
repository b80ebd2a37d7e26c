"""Query sampling: which pairs of segments get shown to annotators.

`uniform` draws both segments uniformly from all segments that lie inside one episode. `stratified` sorts segments
into `n_strata` quantile bins of their true return (sum of task rewards) and draws the pairs as a balanced design:
every (stratum of segment 0, stratum of segment 1) combination equally often, so every bin holds the same share of
segments and close-return and far-return comparisons both appear in fixed proportions. With continuous returns the
marginal distribution of segments is then close to uniform's (quantile bins hold equal counts), with less variance;
where many segments share one return (sparse rewards: AntMaze, MetaWorld), that return fills only its own bin and
the rare returns get a full share.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import rankdata

from prefmoe.errors import PrefMoEError

if TYPE_CHECKING:
    from prefmoe.data.dataset import OfflineDataset

DEFAULT_N_PAIRS = 2000
# Uni-RLHF's labels (and the paper's RIME setting) use 200 steps; shorter presets keep CPU runs cheap.
SEGMENT_LEN_PRESETS: dict[str, int] = {"paper": 200, "cpu": 50, "smoke": 20}
MODES = ("uniform", "stratified")


def segment_returns(dataset: OfflineDataset, starts: np.ndarray, segment_len: int) -> np.ndarray:
    """(B,) sum of task rewards over each segment [start, start + segment_len)."""
    csum = np.concatenate([[0.0], np.cumsum(dataset.rewards, dtype=np.float64)])
    starts = np.asarray(starts, dtype=np.int64)
    return csum[starts + segment_len] - csum[starts]


def sample_pairs(dataset: OfflineDataset, n_pairs: int = DEFAULT_N_PAIRS, segment_len: int = 50,
                 rng: np.random.Generator | None = None, mode: str = "uniform", n_strata: int = 4
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(start0, start1), each (n_pairs,) int64: pairs of distinct segments that never cross an episode end."""
    if rng is None:
        raise PrefMoEError("sample_pairs needs an explicit rng (np.random.default_rng(seed))")
    if mode not in MODES:
        raise PrefMoEError(f"unknown sampling mode {mode!r}; choose one of {', '.join(MODES)}")
    if n_pairs < 1:
        raise PrefMoEError(f"the number of pairs must be positive, got {n_pairs}")
    candidates = dataset.segment_starts(segment_len)
    if candidates.size < 2:
        raise PrefMoEError(
            f"{dataset.source}: only {candidates.size} segment(s) of length {segment_len} fit inside its episodes "
            f"(longest episode: {int(dataset.episode_lengths.max())} steps); use a shorter segment length"
        )
    if mode == "uniform":
        i0, i1 = _distinct_indices(candidates.size, n_pairs, rng)
        return candidates[i0], candidates[i1]
    if n_strata < 1:
        raise PrefMoEError(f"n_strata must be positive, got {n_strata}")
    returns = segment_returns(dataset, candidates, segment_len)
    # Quantile bins by mid-rank: segments with equal returns share a bin (the one their average rank falls in),
    # so a return held by most segments (zero under sparse rewards) fills one bin instead of crowding out the rest.
    quantile = (rankdata(returns, method="average") - 0.5) / returns.size
    strata = np.minimum((quantile * n_strata).astype(np.int64), n_strata - 1)
    members = [np.flatnonzero(strata == s) for s in range(n_strata)]
    members = [m for m in members if m.size]
    # Each pair gets a (stratum 0, stratum 1) combination, all combinations in equal shares, in random order.
    k = len(members)
    combo = rng.permutation(np.arange(n_pairs) % (k * k))
    slots = np.concatenate([combo // k, combo % k])  # (2 * n_pairs,) stratum of each segment slot
    picked = np.empty(2 * n_pairs, dtype=np.int64)
    for s, m in enumerate(members):
        where = np.flatnonzero(slots == s)
        picked[where] = m[rng.integers(m.size, size=where.size)]
    i0, i1 = picked[:n_pairs], picked[n_pairs:]
    same = np.flatnonzero(i0 == i1)
    while same.size:  # redraw the second segment within its stratum; a 1-segment stratum borrows any other
        for j in same:
            m = members[slots[n_pairs + j]]
            i1[j] = m[rng.integers(m.size)] if m.size > 1 else rng.integers(candidates.size)
        same = np.flatnonzero(i0 == i1)
    return candidates[i0], candidates[i1]


def _distinct_indices(n: int, size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two (size,) arrays of indices in [0, n), elementwise distinct, each uniform."""
    i0 = rng.integers(n, size=size)
    i1 = rng.integers(n - 1, size=size)
    i1 = i1 + (i1 >= i0)
    return i0, i1
