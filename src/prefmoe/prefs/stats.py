"""Statistics of a preference pool (`prefmoe labels info P [--json]`).

Definitions (NaN / JSON null wherever the pool lacks what a statistic needs):
- `tie_rate`: fraction of labels that are ties.
- `position_bias`: fraction of non-tie labels that prefer the first segment (0.5 = no bias).
- `gt_agreement`: on labels where both the label and the task-reward teacher's `gt_label` are not ties, the
  fraction that agree. Per annotator (`gt_agreement_per_annotator`: mean, std, min, quantiles, max over annotators
  with at least one such label) and per latent type (`gt_agreement_per_type`).
- `within_type_agreement` / `between_type_agreement`: over pairs labeled more than once, every two non-tie labels
  of the same pair from different annotators is a comparison; the fraction of agreeing comparisons among those
  whose annotators share a latent type, and among those whose types differ. A pool with one label per pair has no
  such comparisons, so both are null there (agreement cannot be told from content without asking twice).
- `label_agreement`: the same over all such comparisons, regardless of type.
- `fleiss_kappa`: Fleiss' kappa over the three categories (first, tie, second) on pairs labeled at least twice,
  in its form for a varying number of raters per item.
- `n_types` and `type_entropy_bits`: distinct latent types among the annotators, and the entropy (bits) of the
  annotators' type frequencies.
- `bayes_ceiling`: mean over non-tie labels of max(p, 1 - p), p = `p_second` = P[label = second | not a tie]
  from the simulator: the accuracy the best possible predictor of each label can expect, given the crowd's
  randomness. It is an expectation: on n labels that predictor's own accuracy is a sum of n Bernoulli(max(p, 1 - p))
  draws over n, so `bayes_ceiling_ci95` is the range it falls in with 95% probability (mean +- 1.96 sqrt(sum q (1 -
  q)) / n, q = max(p, 1 - p), clipped to [0, 1]) and `bayes_ceiling_n` is n. A model's accuracy on a small split can
  exceed the expectation by chance, within about that range; on 23 labels it is about +- 0.15 wide.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from prefmoe.display import number
from prefmoe.prefs.pool import TIE, PreferencePool

QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)
Z95 = 1.959963984540054  # the standard normal's 97.5% quantile


def pool_stats(pool: PreferencePool) -> dict[str, Any]:
    """The pool's statistics as a JSON-ready dict (floats, ints, nested dicts; NaN for unknown)."""
    label = pool.label.astype(np.float64)
    non_tie = label != TIE
    ann = pool.annotators()
    known_ann = ann[ann >= 0]
    pair_ids = pool.pair_ids()
    _, labels_per_pair = np.unique(pair_ids, return_counts=True)
    out: dict[str, Any] = {
        "source": pool.source,
        "segment_len": int(pool.segment_len),
        "n_labels": pool.n_labels,
        "n_pairs": int(labels_per_pair.size),
        "n_annotators": int(np.unique(known_ann).size),
        "unknown_annotator_labels": int((ann < 0).sum()),
        "labels_per_pair_mean": _mean(labels_per_pair),
        "labels_per_annotator": _summary(np.unique(known_ann, return_counts=True)[1]),
        "tie_rate": _mean(~non_tie),
        "position_bias": _mean(label[non_tie] == 0.0),
        "n_corrupted": int(pool.corrupted.sum()) if pool.corrupted is not None else 0,
    }
    out.update(_gt_stats(pool, label, ann))
    out.update(_type_stats(pool, ann))
    out.update(_redundancy_stats(pool, label, ann, pair_ids))
    out.update(_bayes_ceiling(pool, non_tie))
    # Simulated pools know why labels disagree with the teacher (latent types vs noise).
    truth = pool.metadata.get("crowd_truth", {}) if isinstance(pool.metadata.get("crowd_truth"), dict) else {}
    out["disagreement_sources"] = truth.get("disagreement")
    return out


def _bayes_ceiling(pool: PreferencePool, non_tie: np.ndarray) -> dict[str, Any]:
    if pool.p_second is None:
        return {"bayes_ceiling": math.nan, "bayes_ceiling_ci95": None, "bayes_ceiling_n": 0}
    p = pool.p_second.astype(np.float64)[non_tie]
    q = np.maximum(p, 1.0 - p)[np.isfinite(p)]
    if q.size == 0:
        return {"bayes_ceiling": math.nan, "bayes_ceiling_ci95": None, "bayes_ceiling_n": 0}
    mean, half = float(q.mean()), Z95 * math.sqrt(float((q * (1.0 - q)).sum())) / q.size
    return {"bayes_ceiling": mean, "bayes_ceiling_ci95": [max(0.0, mean - half), min(1.0, mean + half)],
            "bayes_ceiling_n": int(q.size)}


def _gt_stats(pool: PreferencePool, label: np.ndarray, ann: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {"gt_agreement": math.nan, "gt_tie_rate": math.nan,
                           "gt_agreement_per_annotator": _summary(np.zeros(0)), "gt_agreement_per_type": {}}
    if not pool.has_ground_truth:
        return out
    gt = pool.gt_label.astype(np.float64)  # type: ignore[union-attr]
    known = np.isfinite(gt)
    out["gt_tie_rate"] = _mean(gt[known] == TIE)
    both = known & (gt != TIE) & (label != TIE)
    agree = label == gt
    out["gt_agreement"] = _mean(agree[both])
    per_ann = [_mean(agree[both & (ann == a)]) for a in np.unique(ann[both & (ann >= 0)])]
    out["gt_agreement_per_annotator"] = _summary(np.asarray(per_ann))
    if pool.annotator_type is not None:
        types = pool.annotator_type
        out["gt_agreement_per_type"] = {str(int(t)): _mean(agree[both & (types == t)])
                                        for t in np.unique(types[both & (types >= 0)])}
    return out


def _type_stats(pool: PreferencePool, ann: np.ndarray) -> dict[str, Any]:
    if pool.annotator_type is None or not (pool.annotator_type >= 0).any():
        return {"n_types": 0, "type_entropy_bits": math.nan, "annotators_per_type": {}}
    types = pool.annotator_type
    # One type per annotator (its first label's); labels of unknown annotators count as one annotator each.
    rows = np.flatnonzero(types >= 0)
    keys = np.where(ann[rows] >= 0, ann[rows], -1 - rows)
    _, first = np.unique(keys, return_index=True)
    ann_types = types[rows[first]]
    values, counts = np.unique(ann_types, return_counts=True)
    freq = counts / counts.sum()
    return {"n_types": int(values.size), "type_entropy_bits": float(-(freq * np.log2(freq)).sum()),
            "annotators_per_type": {str(int(t)): int(c) for t, c in zip(values, counts, strict=True)}}


def _redundancy_stats(pool: PreferencePool, label: np.ndarray, ann: np.ndarray, pair_ids: np.ndarray
                      ) -> dict[str, Any]:
    order = np.argsort(pair_ids, kind="stable")
    ids = pair_ids[order]
    bounds = np.flatnonzero(np.diff(ids)) + 1
    groups = [g for g in np.split(order, bounds) if g.size > 1]
    out: dict[str, Any] = {"n_pairs_multi_labeled": len(groups), "fleiss_kappa": _fleiss_kappa(label, groups)}
    types = pool.annotator_type
    n_agree = {"all": 0, "within": 0, "between": 0}
    n_comp = {"all": 0, "within": 0, "between": 0}
    for g in groups:
        g = g[label[g] != TIE]
        if g.size < 2:
            continue
        i, j = np.triu_indices(g.size, k=1)
        a, b = g[i], g[j]
        # Two labels of the same annotator measure its consistency, not agreement between annotators.
        distinct = (ann[a] != ann[b]) | (ann[a] < 0)
        a, b = a[distinct], b[distinct]
        agree = label[a] == label[b]
        n_agree["all"] += int(agree.sum())
        n_comp["all"] += int(agree.size)
        if types is not None:
            typed = (types[a] >= 0) & (types[b] >= 0)
            same = typed & (types[a] == types[b])
            diff = typed & (types[a] != types[b])
            n_agree["within"] += int(agree[same].sum())
            n_comp["within"] += int(same.sum())
            n_agree["between"] += int(agree[diff].sum())
            n_comp["between"] += int(diff.sum())
    for key, name in (("all", "label_agreement"), ("within", "within_type_agreement"),
                      ("between", "between_type_agreement")):
        out[name] = n_agree[key] / n_comp[key] if n_comp[key] else math.nan
        out[f"{name}_comparisons"] = n_comp[key]
    return out


def _fleiss_kappa(label: np.ndarray, groups: list[np.ndarray]) -> float:
    """Fleiss' kappa over categories first / tie / second, with a varying number of raters per pair."""
    if not groups:
        return math.nan
    counts = np.array([[np.sum(label[g] == c) for c in (0.0, TIE, 1.0)] for g in groups], dtype=np.float64)
    n = counts.sum(axis=1)  # raters per pair, all >= 2
    p_i = ((counts**2).sum(axis=1) - n) / (n * (n - 1))
    p_bar = p_i.mean()
    p_j = counts.sum(axis=0) / n.sum()
    p_e = float((p_j**2).sum())
    if p_e >= 1.0:
        return math.nan  # every label in one category: agreement by chance is total, kappa undefined
    return float((p_bar - p_e) / (1.0 - p_e))


def _mean(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(x.mean()) if x.size else math.nan


def _summary(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    keys = ["n", "mean", "std", "min", *(f"q{int(q * 100):02d}" for q in QUANTILES), "max"]
    if not x.size:
        return {k: (0 if k == "n" else math.nan) for k in keys}
    values = [x.size, x.mean(), x.std(), x.min(), *np.quantile(x, QUANTILES), x.max()]
    return {k: (int(v) if k == "n" else float(v)) for k, v in zip(keys, values, strict=True)}


def format_stats(stats: dict[str, Any]) -> str:
    """A compact human-readable table of `pool_stats` output."""
    fmt = number

    rows: list[tuple[str, str]] = []
    for key, value in stats.items():
        if key.endswith("_comparisons") and value == 0:
            continue
        if isinstance(value, dict):
            if not value:
                continue
            if key in ("labels_per_annotator", "gt_agreement_per_annotator"):
                if not value.get("n"):
                    continue
                text = (f"mean {fmt(value['mean'])} std {fmt(value['std'])} min {fmt(value['min'])} "
                        f"median {fmt(value['q50'])} max {fmt(value['max'])} (n={value['n']})")
            else:
                text = "  ".join(f"{k}: {fmt(v)}" for k, v in value.items())
            rows.append((key, text))
        elif isinstance(value, list):
            rows.append((key, " - ".join(fmt(v) for v in value)))
        else:
            rows.append((key, fmt(value)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
