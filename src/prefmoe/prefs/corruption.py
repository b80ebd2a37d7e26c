"""Extra label corruption: flip a fraction of the non-tie labels of a pool, flagged in its ground truth.

Which labels flip depends only on the pool's labels and the seed, so every method trained on the corrupted pool
sees exactly the same flips.
"""

from __future__ import annotations

import numpy as np

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import PreferencePool


def flip_labels(pool: PreferencePool, rate: float, seed: int) -> PreferencePool:
    """A copy of `pool` with round(rate * n_non_tie) non-tie labels flipped (0 <-> 1) and marked `corrupted`.

    Earlier `corrupted` flags are kept; ties are never touched. The flips are recorded in
    metadata["corruption"] (a list, one entry per call). A known `p_second` of a non-tie label becomes
    (1 - rate) * p + rate * (1 - p): the label's probability once a predictor cannot tell which labels flipped,
    so the Bayes ceiling of the corrupted pool stays an honest bound.
    """
    if not 0.0 <= rate <= 1.0:
        raise PrefMoEError(f"flip rate must be in [0, 1], got {rate}")
    non_tie = np.flatnonzero(pool.non_tie_mask())
    n_flip = int(round(rate * non_tie.size))
    rng = np.random.default_rng(seed)
    flipped = np.sort(rng.choice(non_tie, size=n_flip, replace=False)) if n_flip else np.zeros(0, np.int64)
    label = pool.label.astype(np.float32, copy=True)
    label[flipped] = 1.0 - label[flipped]
    corrupted = np.zeros(pool.n_labels, bool) if pool.corrupted is None else pool.corrupted.astype(bool, copy=True)
    corrupted[flipped] = True
    changes: dict[str, np.ndarray] = {"corrupted": corrupted}
    if pool.p_second is not None:
        p = pool.p_second.astype(np.float32, copy=True)
        p[non_tie] = (1.0 - rate) * p[non_tie] + rate * (1.0 - p[non_tie])
        changes["p_second"] = p
    meta = dict(pool.metadata)
    meta["corruption"] = [*meta.get("corruption", []),
                          {"kind": "flip", "rate": float(rate), "seed": int(seed), "n_flipped": n_flip}]
    return pool.with_labels(label, metadata=meta, **changes)
