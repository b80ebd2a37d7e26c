"""Aggregating redundant labels into one label per pair: majority vote and Dawid-Skene.

Ties: a pair whose "equal" votes are a strict majority of its labels gets a tie; otherwise only its non-tie
votes decide (a pair with no non-tie vote, or an exact split, is a tie too).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import FIRST, SECOND, TIE, PreferencePool

METHODS = ("majority", "dawid-skene")


def _votes(pool: PreferencePool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(pair index per label (M,), first row of each pair (P,), votes for second / first / tie per pair (P,))."""
    if pool.n_labels == 0:
        raise PrefMoEError(f"{pool.source}: the pool holds no labels to aggregate")
    _, first_row, inverse = np.unique(pool.pair_ids(), return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    n = first_row.size
    second = np.bincount(inverse, weights=pool.label == SECOND, minlength=n)
    first = np.bincount(inverse, weights=pool.label == FIRST, minlength=n)
    tie = np.bincount(inverse, weights=pool.label == TIE, minlength=n)
    return inverse, first_row, second, first, tie


def _aggregated_pool(pool: PreferencePool, first_row: np.ndarray, label: np.ndarray, tie_majority: np.ndarray,
                     info: dict[str, Any]) -> PreferencePool:
    label = label.astype(np.float32)
    label[tie_majority] = TIE
    n = first_row.size
    corrupted = None
    if pool.corrupted is not None:
        _, _, inverse = np.unique(pool.pair_ids(), return_index=True, return_inverse=True)
        corrupted = np.bincount(inverse.reshape(-1), weights=pool.corrupted, minlength=n) > 0
    types = None if pool.annotator_type is None else np.full(n, -1, dtype=np.int64)
    meta = dict(pool.metadata)
    meta["aggregation"] = {**info, "n_labels_in": pool.n_labels, "n_pairs": n}
    return PreferencePool(
        start0=pool.start0[first_row], start1=pool.start1[first_row], label=label, segment_len=pool.segment_len,
        annotator=np.full(n, -1, dtype=np.int64), query_order=None, pair_id=pool.pair_ids()[first_row],
        gt_label=None if pool.gt_label is None else pool.gt_label[first_row], annotator_type=types,
        corrupted=corrupted, p_second=None, metadata=meta, source=pool.source,
    )


def majority_vote(pool: PreferencePool) -> PreferencePool:
    """One label per pair: the more frequent of first/second among its non-tie votes (see the tie rule above)."""
    _, first_row, second, first, tie = _votes(pool)
    label = np.where(second > first, SECOND, np.where(first > second, FIRST, TIE))
    return _aggregated_pool(pool, first_row, label, tie > second + first, {"method": "majority"})


def dawid_skene(pool: PreferencePool, max_iter: int = 100, tol: float = 1e-6, prior: float = 1.0) -> PreferencePool:
    """One label per pair from the Dawid-Skene model (binary, EM): each annotator has its own probability of
    answering "second" when the second segment is truly better (sensitivity) and "first" when the first is
    (specificity); pairs' true labels are latent. Ties are left out of the EM and handled by the tie rule.

    `prior` adds 2 x prior pseudo-votes of a correct and prior of a wrong answer to every annotator's confusion
    counts, so annotators with few labels do not get certainty and the EM does not swap the classes (annotators
    are presumed better than chance until the data say otherwise). Initialized from the majority vote; pairs
    that the tie rule makes ties take no part.
    """
    inverse, first_row, second, first, tie = _votes(pool)
    tie_majority = tie > second + first
    ann = pool.annotators()
    rows = np.flatnonzero((pool.label != TIE) & ~tie_majority[inverse])
    y = (pool.label[rows] == SECOND).astype(np.float64)  # (R,)
    item = inverse[rows]
    _, who = np.unique(ann[rows], return_inverse=True)
    who = who.reshape(-1)
    n_items, n_ann = first_row.size, int(who.max()) + 1 if rows.size else 0
    q = np.where(second + first > 0, second / np.maximum(second + first, 1), 0.5)  # (P,) P[true second]
    sens = spec = np.full(n_ann, 0.5)
    iterations = 0
    for iterations in range(1, max_iter + 1):  # noqa: B007  (reported after the loop)
        # M step: class prior and each annotator's confusion from the soft labels
        pi = np.clip(q.mean(), 1e-6, 1 - 1e-6)
        qi = q[item]
        sens = (np.bincount(who, qi * y, n_ann) + 2 * prior) / (np.bincount(who, qi, n_ann) + 3 * prior)
        spec = (np.bincount(who, (1 - qi) * (1 - y), n_ann) + 2 * prior) / (np.bincount(who, 1 - qi, n_ann)
                                                                           + 3 * prior)
        # E step: posterior of "second is better" per pair, in log space
        log1 = np.log(pi) + np.bincount(item, y * np.log(sens[who]) + (1 - y) * np.log(1 - sens[who]), n_items)
        log0 = np.log(1 - pi) + np.bincount(item, (1 - y) * np.log(spec[who]) + y * np.log(1 - spec[who]), n_items)
        new_q = 1.0 / (1.0 + np.exp(np.clip(log0 - log1, -60, 60)))
        new_q = np.where((second + first > 0) & ~tie_majority, new_q, 0.5)
        delta = float(np.abs(new_q - q).max())
        q = new_q
        if delta < tol:
            break
    label = np.where(q > 0.5, SECOND, np.where(q < 0.5, FIRST, TIE))
    annotator_ids = np.unique(ann[rows]).tolist()
    info = {"method": "dawid-skene", "iterations": iterations,
            "annotators": {str(a): {"sensitivity": float(sens[i]), "specificity": float(spec[i])}
                           for i, a in enumerate(annotator_ids)}}
    return _aggregated_pool(pool, first_row, label, tie_majority, info)


def aggregate(pool: PreferencePool, method: str) -> PreferencePool:
    """`majority` or `dawid-skene` aggregation of a pool with several labels per pair."""
    if method == "majority":
        return majority_vote(pool)
    if method == "dawid-skene":
        return dawid_skene(pool)
    raise PrefMoEError(f"unknown aggregation {method!r}; choose one of {', '.join(METHODS)}")
