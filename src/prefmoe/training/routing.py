"""Routing analysis of a mixture of experts: how the load is spread and what the router's choice tells apart."""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.metrics import adjusted_mutual_info_score


def entropy(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """Shannon entropy in nats along `axis` (0 log 0 = 0)."""
    p = np.asarray(p, dtype=np.float64)
    return -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0), axis=axis)


def routing_mutual_information(gates: np.ndarray) -> float:
    """I(segment; expert) = H(mean_i g_i) - mean_i H(g_i) for gates (N, K).

    Zero when the router outputs the same weights for every segment (balanced or not); log K at most, reached
    by one-hot gates spread evenly over the experts.
    """
    g = np.asarray(gates, dtype=np.float64)
    return float(entropy(g.mean(axis=0)) - entropy(g).mean())


def pair_experts(pair_gates: np.ndarray) -> np.ndarray:
    """(M,) the argmax expert of the mean of each pair's two segments' weights; pair_gates is (M, 2, K)."""
    return np.asarray(pair_gates).mean(axis=1).argmax(axis=1)


def ami_with_null(assign: np.ndarray, truth: np.ndarray, n_shuffles: int = 200, seed: int = 0) -> dict[str, float]:
    """AMI between two labelings, against a permutation null (`truth` shuffled `n_shuffles` times).

    p_value = (1 + #null >= observed) / (1 + n_shuffles): the chance of an AMI this high with no association.
    """
    assign, truth = np.asarray(assign), np.asarray(truth)
    observed = float(adjusted_mutual_info_score(truth, assign))
    rng = np.random.default_rng(seed)
    null = np.array([adjusted_mutual_info_score(rng.permutation(truth), assign) for _ in range(n_shuffles)])
    return {
        "ami": observed,
        "null_mean": float(null.mean()) if null.size else float("nan"),
        "null_p95": float(np.quantile(null, 0.95)) if null.size else float("nan"),
        "p_value": float((1 + np.sum(null >= observed - 1e-12)) / (1 + n_shuffles)),
    }


def ami_fields(name: str, stats: dict[str, float] | None) -> dict[str, Any]:
    """`ami_<name>` and `ami_<name>_null` (the null's mean, 95th percentile and p-value) of an `ami_with_null`
    result, both None when there is none (too few labeled items or classes)."""
    return {f"ami_{name}": None if stats is None else stats["ami"],
            f"ami_{name}_null": None if stats is None else {k: v for k, v in stats.items() if k != "ami"}}


def routing_report(pair_gates: np.ndarray, truths: dict[str, np.ndarray | None], n_shuffles: int = 200,
                   seed: int = 0) -> dict[str, Any]:
    """Utilization, entropy, mutual information and, per truth (e.g. `type`), the AMI of the pair's expert with it.

    `pair_gates` (M, 2, K). A truth is an (M,) array (integer: negative = unknown; float: NaN = unknown; bool);
    rows with unknown truth are left out of its AMI. A truth that is None or takes a single known value carries no
    information about routing and reports None.
    """
    g = np.asarray(pair_gates, dtype=np.float64)
    seg = g.reshape(-1, g.shape[-1])  # (2M, K) every segment's weights
    experts = pair_experts(g)
    out: dict[str, Any] = {
        "experts": int(g.shape[-1]),
        "utilization": seg.mean(axis=0).tolist(),
        "entropy": float(entropy(seg).mean()),
        "mutual_information": float(routing_mutual_information(seg)),
        "pair_expert_counts": np.bincount(experts, minlength=g.shape[-1]).tolist(),
    }
    for name, truth in truths.items():
        stats = None
        if truth is not None:
            t = np.asarray(truth)
            known = t >= 0 if np.issubdtype(t.dtype, np.integer) else np.isfinite(t.astype(np.float64))
            if known.sum() >= 2 and np.unique(t[known]).size >= 2:
                stats = ami_with_null(experts[known], t[known].astype(np.int64), n_shuffles, seed)
        out.update(ami_fields(name, stats))
    types = truths.get("type")
    if types is not None:
        t = np.asarray(types)
        pair_mean = g.mean(axis=1)  # (M, K) the mean of each pair's two segments' weights
        out["load_by_type"] = {str(int(k)): pair_mean[t == k].mean(axis=0).tolist() for k in np.unique(t) if k >= 0}
    return out


CONFIDENT = 0.9  # an annotator's membership is confident when its largest weight is at least this


def annotator_types(ids: np.ndarray, annotator: np.ndarray | None, annotator_type: np.ndarray | None) -> np.ndarray:
    """(A,) the latent type of each annotator id (A,) from per-label (M,) arrays (its first label's); -1 unknown."""
    out = np.full(np.shape(ids), -1, dtype=np.int64)
    if annotator is None or annotator_type is None:
        return out
    labeled, first = np.unique(np.asarray(annotator), return_index=True)
    types = dict(zip(labeled.tolist(), np.asarray(annotator_type)[first].tolist(), strict=True))
    return np.array([types.get(int(a), -1) for a in ids], dtype=np.int64)


def membership_report(ids: np.ndarray, memberships: np.ndarray, population: np.ndarray, types: np.ndarray,
                      n_shuffles: int = 200, seed: int = 0, confident: float = CONFIDENT,
                      groups: np.ndarray | None = None, rationality: np.ndarray | None = None) -> dict[str, Any]:
    """How an annotator-aware model spreads the annotators over its experts, and whether that follows their types.

    `memberships` (A, K) is q_a of each annotator id of `ids` (A,), `population` (K,) pi, `types` (A,) each
    annotator's latent type (-1 unknown). `ami_type` is the AMI between each annotator's argmax expert and its
    type over the annotators of known type (one row per annotator, not per label), with its permutation null;
    `confident_share` the share of annotators whose largest membership is at least `confident`;
    `expert_annotators` the annotators per argmax expert (an expert no annotator holds is unused);
    `annotators` each one's id, type, argmax expert and its weight, and with `rationality` (A,) its learned beta_a.

    With `groups` (a group id per latent type: the types the pool's labels can tell apart, `prefs.crowd.
    identifiable_groups`), also `ami_type_ceiling`, the AMI with the types of a model that recovers every group
    exactly (the most `ami_type` can reach on this pool), and `ami_group`, the AMI between the argmax experts and
    the groups, with its null.
    """
    q = np.asarray(memberships, dtype=np.float64).reshape(-1, np.shape(population)[0])
    t = np.asarray(types)
    choice = q.argmax(axis=1)
    known = t >= 0
    stats = None
    if known.sum() >= 2 and np.unique(t[known]).size >= 2:
        stats = ami_with_null(choice[known], t[known], n_shuffles, seed)
    grouped: dict[str, Any] = {}
    if groups is not None and stats is not None:
        g = np.asarray(groups)[t[known]]
        grouped["type_groups"] = np.asarray(groups).tolist()
        grouped["ami_type_ceiling"] = float(adjusted_mutual_info_score(t[known], g))
        grouped.update(ami_fields("group", ami_with_null(choice[known], g, n_shuffles, seed)
                                  if np.unique(g).size >= 2 else None))
    return {
        "n_annotators": int(q.shape[0]),
        "n_typed": int(known.sum()),
        "population": np.asarray(population, dtype=np.float64).tolist(),
        "expert_annotators": np.bincount(choice, minlength=q.shape[1]).tolist(),
        "membership_entropy": float(entropy(q).mean()) if q.size else None,
        "confident_share": float(np.mean(q.max(axis=1) >= confident)) if q.size else None,
        **ami_fields("type", stats),
        **grouped,
        "annotators": [{"id": int(a), "type": int(t[i]), "expert": int(choice[i]), "weight": float(q[i].max()),
                        **({} if rationality is None else {"rationality": float(rationality[i])})}
                       for i, a in enumerate(np.asarray(ids).tolist())],
    }
