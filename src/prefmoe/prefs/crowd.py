"""The simulated crowd: heterogeneous annotators with known ground truth, assigned to pairs and labeling them.

The crowd separates the causes of disagreement with the task-reward teacher: latent types (style criteria the
annotator values besides task progress), myopia, intra-annotator inconsistency (per-query jitter, drift along
its query order), bounded rationality and mistakes, careless and adversarial annotators. Every label records its
annotator, query order, latent type, the teacher's label and the probability the annotator used, and the pool's
metadata counts which cause produced each disagreement (`crowd_truth`).

Determinism and nesting: annotator i's traits come from its own seed stream (crowd seed, i), the pairs from
another (crowd seed) stream, so the 10-annotator crowd is the first 10 of the 25, of the 50, of the 100, and a
crowd of any size labels the same pairs.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from prefmoe.config_base import ConfigDict
from prefmoe.data.dataset import OfflineDataset
from prefmoe.envs.tasks import ANTMAZE
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.annotator import ADVERSARIAL, CARELESS, NORMAL, Annotator
from prefmoe.prefs.criteria import dataset_domain, segment_criteria, teacher_labels
from prefmoe.prefs.pool import TIE, PreferencePool, dataset_metadata
from prefmoe.prefs.sampling import sample_pairs, segment_returns

ASSIGNMENTS = ("random", "by-content", "by-feature")
CAUSES = ("type", "myopia", "inconsistency", "noise", "careless", "adversarial")
# Real AntMaze crowds tie 13-20% of the time against 2-15% on locomotion (sparse rewards: many segments look
# alike); the annotators' tie threshold is scaled up there. Reasoned from a normal score difference (P[|z| < 0.16]
# ~ 13%), not measured on real data: no AntMaze data is built here yet.
DOMAIN_TIE_FACTOR: dict[str, float] = {ANTMAZE: 2.0}
# Seed streams under the crowd seed, so changing one part (e.g. the crowd size) leaves the others alone.
_PAIRS, _ANNOTATORS, _LABELS, _ASSIGN = 0, 1, 2, 3


@dataclass(frozen=True)
class CrowdConfig(ConfigDict):
    """A simulated crowd. The defaults are the `mixed` preset, calibrated to Uni-RLHF's real crowds."""

    n_annotators: int = 100
    """Crowd size; a crowd of N holds the first N annotators of any larger crowd with the same seed."""
    n_types: int = 6
    """Number of latent types. Type 0 values task progress only; type j > 0 also values style criteria."""
    type_zipf: float = 1.0
    """Type frequencies are proportional to 1 / (j + 1)^type_zipf (long-tailed)."""
    style_strength: float = 1.0
    """Weight of a type's style criteria on the standardized scale (task progress has weight 1)."""
    type_spread: float = 0.1
    """Standard deviation of an annotator's style weights around its type's centroid."""
    rationality: float = 2.0
    """Boltzmann beta on dS / std(dS); <= 0 means perfectly rational."""
    rationality_spread: float = 0.5
    """Log-normal spread of beta across annotators."""
    myopia: float = 1.0
    """Discount gamma over the segment (1 = not myopic)."""
    mistake: float = 0.05
    """Probability that a non-tie label is flipped by mistake."""
    tie: float = 0.08
    """Says "equal" when |dS| / std(dS) is at most this."""
    skip: float = 0.0
    """Target fraction of skipped queries (both segments unremarkable to the annotator); skipped pairs get no label."""
    jitter: float = 0.1
    """Per-query noise (std) on the style weights."""
    drift: float = 0.1
    """Std of the style weights' random-walk drift over an annotator's queries."""
    careless: float = 0.04
    """Fraction of annotators who answer uniformly at random."""
    adversarial: float = 0.01
    """Fraction of annotators who reverse their preferences."""
    assignment: str = "random"
    """`random` (independent of content), `by-content` (annotators of one type see one return region) or
    `by-feature` (annotators of one type see one region of the pair's mean first observation coordinate, e.g.
    the torso height on locomotion: a criterion that switches with a feature visible in every step)."""
    redundancy: int = 1
    """Labels per pair, each by a distinct annotator."""
    teacher_tie_per_step: float = 0.05
    """The task-reward teacher ties when |dR| <= this x segment length (Uni-RLHF: 10 at length 200)."""
    seed: int = 0
    """Crowd seed: pairs, annotators, assignment and labels all derive from it."""

    unknown_field_noun: ClassVar[str] = "crowd setting"
    choices: ClassVar[dict[str, Any]] = {"assignment": ASSIGNMENTS}

    def validate(self) -> None:
        self.require(self.n_annotators >= 1, "n_annotators", "at least 1")
        self.require(self.n_types >= 1, "n_types", "at least 1")
        for name in ("mistake", "skip", "careless", "adversarial"):
            self.require(0.0 <= getattr(self, name) <= 1.0, name, "in [0, 1]")
        self.require(self.careless + self.adversarial <= 1.0, "careless", "at most 1 - adversarial")
        self.require(0.0 < self.myopia <= 1.0, "myopia", "in (0, 1]")
        for name in ("type_zipf", "style_strength", "type_spread", "rationality_spread", "tie", "jitter", "drift",
                     "teacher_tie_per_step"):
            self.require(getattr(self, name) >= 0, name, "non-negative")
        self.require(1 <= self.redundancy <= self.n_annotators, "redundancy",
                     f"between 1 and n_annotators ({self.n_annotators})")


_NO_NOISE = {"rationality": 0.0, "rationality_spread": 0.0, "mistake": 0.0, "jitter": 0.0, "drift": 0.0,
             "careless": 0.0, "adversarial": 0.0, "type_spread": 0.0, "tie": 0.0, "n_types": 1}
# Presets as overrides of the defaults (`mixed`). `flip`, `types`, `types-drift` and `mixed` are matched to about
# the same agreement with the teacher (~0.7 on non-tie pairs of hopper-medium-replay) through different causes;
# the B-Pref teachers are one-type, otherwise noiseless crowds with one imperfection each.
PRESETS: dict[str, CrowdConfig] = {
    "mixed": CrowdConfig(),
    "flip": CrowdConfig(**{**_NO_NOISE, "mistake": 0.29, "tie": 0.08}),
    "types": CrowdConfig(**{**_NO_NOISE, "n_types": 6, "type_zipf": 0.5, "style_strength": 3.0, "type_spread": 0.1,
                            "rationality": 8.0, "tie": 0.08}),
    "types-drift": CrowdConfig(**{**_NO_NOISE, "n_types": 6, "style_strength": 1.2, "type_spread": 0.1,
                                  "rationality": 8.0, "jitter": 0.5, "drift": 1.0, "tie": 0.08}),
    "oracle": CrowdConfig(**_NO_NOISE),
    "mistake": CrowdConfig(**{**_NO_NOISE, "mistake": 0.1}),
    "stoc": CrowdConfig(**{**_NO_NOISE, "rationality": 1.0}),
    "myopic": CrowdConfig(**{**_NO_NOISE, "myopia": 0.9}),
    "skip": CrowdConfig(**{**_NO_NOISE, "skip": 0.1}),
    "equal": CrowdConfig(**{**_NO_NOISE, "tie": 0.1}),
    "switch": CrowdConfig(**{**_NO_NOISE, "n_types": 2, "type_zipf": 0.0, "style_strength": 3.0, "rationality": 8.0,
                             "tie": 0.08}),
}


PRESET_NOTES: dict[str, str] = {
    "mixed": "the default: a few long-tailed types, bounded rationality, mistakes, drift, 5% careless/adversarial",
    "flip": "one type, perfectly rational, 29% random mistakes",
    "types": "six latent types with strong styles, little noise",
    "types-drift": "latent types plus per-query jitter and drift of each annotator's weights",
    "oracle": "B-Pref oracle: the task reward, perfectly rational",
    "mistake": "B-Pref mistake: oracle with 10% flips",
    "stoc": "B-Pref stochastic: Boltzmann with beta 1 on the standardized difference",
    "myopic": "B-Pref myopic: discount 0.9 over the segment",
    "skip": "B-Pref skip: skips about 10% of queries (both segments unremarkable)",
    "equal": "B-Pref equal: ties when |dS| / std(dS) <= 0.1",
    "switch": "two equally frequent types (task only; task and a strong first style criterion), little noise: with "
              "`by-feature` assignment the criterion switches with a segment feature",
}


def crowd_config(preset: str = "mixed", **overrides: Any) -> CrowdConfig:
    """PRESETS[preset] with `overrides` (CrowdConfig.from_preset: None keeps the preset's value)."""
    return CrowdConfig.from_preset(PRESETS, preset, "crowd preset", **overrides)


# ----------------------------------------------------------------------------- annotators
def type_frequencies(config: CrowdConfig) -> np.ndarray:
    """(n_types,) long-tailed (Zipf-like) probability of each latent type."""
    f = 1.0 / np.arange(1, config.n_types + 1, dtype=np.float64) ** config.type_zipf
    return f / f.sum()


def type_centroids(config: CrowdConfig, n_criteria: int) -> np.ndarray:
    """(n_types, K) weights: task (column 0) is 1 for every type; type 0 values nothing else.

    Type j > 0 values the style criteria of the j-th non-empty subset (singletons first, then pairs), each with
    `style_strength` / sqrt(subset size), so every type's style weighs the same in total.
    """
    n_style = n_criteria - 1
    subsets: list[tuple[int, ...]] = [(s,) for s in range(n_style)]
    subsets += [(a, b) for a in range(n_style) for b in range(a + 1, n_style)]
    out = np.zeros((config.n_types, n_criteria))
    out[:, 0] = 1.0
    for j in range(1, config.n_types):
        subset = subsets[(j - 1) % len(subsets)] if subsets else ()
        for s in subset:
            out[j, 1 + s] = config.style_strength / np.sqrt(len(subset))
    return out


def build_annotators(config: CrowdConfig, n_criteria: int, tie_factor: float = 1.0) -> list[Annotator]:
    """The crowd's first `n_annotators` annotators, each drawn from its own seed stream (so pools nest).

    `tie_factor` scales the tie threshold (DOMAIN_TIE_FACTOR of the data's domain)."""
    centroids = type_centroids(config, n_criteria)
    freq = type_frequencies(config)
    out = []
    for i in range(config.n_annotators):
        rng = np.random.default_rng([config.seed, _ANNOTATORS, i])
        t = int(rng.choice(config.n_types, p=freq))
        u = rng.random()
        kind = CARELESS if u < config.careless else ADVERSARIAL if u < config.careless + config.adversarial else NORMAL
        weights = centroids[t].copy()
        weights[1:] += rng.normal(0.0, config.type_spread, size=n_criteria - 1) if config.type_spread > 0 else 0.0
        beta = config.rationality * float(np.exp(config.rationality_spread * rng.normal())) \
            if config.rationality > 0 else 0.0
        out.append(Annotator(id=i, type=t, kind=kind, weights=weights, beta=beta, gamma=config.myopia,
                             mistake=config.mistake, tie=config.tie * tie_factor, skip=config.skip,
                             jitter=config.jitter, drift=config.drift))
    return out


# ----------------------------------------------------------------------------- assignment
def assign(pair_value: np.ndarray, annotators: list[Annotator], config: CrowdConfig
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pair index, annotator index, query order), each (P * r,): every pair gets r distinct annotators and every
    annotator the same number of labels within one.

    `random` ignores content. `by-content` and `by-feature` sort the pairs by `pair_value` (P,) and the
    annotators by type and give each annotator a contiguous block, so annotators of one type judge one region of
    the data. The query
    order (the order an annotator sees its pairs, along which it drifts) is a random permutation of its labels.
    """
    n_pairs, n_ann, r = pair_value.shape[0], len(annotators), config.redundancy
    rng = np.random.default_rng([config.seed, _ASSIGN])
    if config.assignment == "random":
        pair_order = rng.permutation(n_pairs)
        ann_order = rng.permutation(n_ann)
        slot = np.arange(n_pairs)[:, None] * r + np.arange(r)[None, :]  # (P, r) consecutive slots: distinct if r <= N
        who = ann_order[slot % n_ann]
    else:
        pair_order = np.argsort(pair_value, kind="stable")
        ann_order = np.array(sorted(range(n_ann), key=lambda a: (annotators[a].type, a)), dtype=np.int64)
        block = (np.arange(n_pairs) * n_ann) // n_pairs  # (P,) contiguous, balanced within one
        who = ann_order[(block[:, None] + np.arange(r)[None, :]) % n_ann]
    pair_idx = np.repeat(pair_order, r)
    ann_idx = who.reshape(-1)
    query = np.zeros_like(ann_idx)
    for a in range(n_ann):
        rows = np.flatnonzero(ann_idx == a)
        query[rows] = rng.permutation(rows.size)
    return pair_idx.astype(np.int64), ann_idx.astype(np.int64), query.astype(np.int64)


def pair_values(dataset: OfflineDataset, start0: np.ndarray, start1: np.ndarray, segment_len: int,
                assignment: str) -> np.ndarray:
    """(P,) what a content assignment sorts the pairs by: the mean segment return of the pair (`by-content`,
    also given for `random`, which ignores it) or the mean of observation[0] over the pair's steps (`by-feature`)."""
    if assignment == "by-feature":
        idx = np.concatenate([start0, start1])[:, None] + np.arange(segment_len)  # (2P, T)
        first = dataset.observations[idx, 0].astype(np.float64).mean(axis=1)  # (2P,)
        return (first[:start0.shape[0]] + first[start0.shape[0]:]) / 2
    return (segment_returns(dataset, start0, segment_len) + segment_returns(dataset, start1, segment_len)) / 2


# ----------------------------------------------------------------------------- labeling
def criteria_scale(totals: np.ndarray) -> np.ndarray:
    """(K,) each criterion's std over the segments `totals` (N, K), 0 where it is constant: labels weigh every
    criterion in units of its own spread, so weights are comparable (a constant one weighs nothing)."""
    scale = totals.std(axis=0)
    return np.where(scale < 1e-12, 0.0, scale)


def _safe_std(x: np.ndarray) -> np.ndarray:
    s = x.std(axis=0)
    return np.where(s < 1e-12, 1.0, s)


def label_pairs(dataset: OfflineDataset, start0: np.ndarray, start1: np.ndarray, segment_len: int,
                config: CrowdConfig, domain: str | None = None, preset: str | None = None) -> PreferencePool:
    """The crowd's labels of the pairs (start0[i], start1[i]): `redundancy` labels per pair, skipped ones dropped.

    Scale-free by construction: criteria are standardized over the segments of these pairs and each annotator's
    score differences by their spread over these pairs, so the same pair can be judged differently inside a pool
    of other pairs (as a person judges relative to what they have seen).
    """
    start0 = np.asarray(start0, dtype=np.int64)
    start1 = np.asarray(start1, dtype=np.int64)
    dataset.check_segments(start0, segment_len, "pair segment 0")
    dataset.check_segments(start1, segment_len, "pair segment 1")
    domain = domain or dataset_domain(dataset)
    n_pairs = start0.shape[0]
    crit = segment_criteria(dataset, np.concatenate([start0, start1]), segment_len, domain)
    # each criterion in units of its std over the pool's segments, so weights are comparable; constant ones -> 0
    scale = criteria_scale(crit.totals)
    const = scale == 0.0
    scale = np.where(const, 1.0, scale)
    z_undisc = np.where(const, 0.0, crit.totals / scale)
    z_disc = z_undisc if config.myopia == 1.0 else np.where(const, 0.0, crit.discounted(config.myopia) / scale)
    d_undisc = z_undisc[n_pairs:] - z_undisc[:n_pairs]  # (P, K) second minus first
    d_disc = z_disc[n_pairs:] - z_disc[:n_pairs]
    annotators = build_annotators(config, len(crit.names), DOMAIN_TIE_FACTOR.get(domain, 1.0))
    w_base = np.stack([a.weights for a in annotators])  # (A, K)
    sd_undisc = _safe_std(d_undisc @ w_base.T)  # (A,) scale-free units of each annotator's own score
    sd_disc = _safe_std(d_disc @ w_base.T)

    pair_idx, ann_idx, query = assign(pair_values(dataset, start0, start1, segment_len, config.assignment),
                                      annotators, config)
    n_labels = pair_idx.shape[0]

    w_query = np.zeros((n_labels, w_base.shape[1]))
    draw = np.zeros(n_labels)
    for a, ann in enumerate(annotators):
        rows = np.flatnonzero(ann_idx == a)
        rows = rows[np.argsort(query[rows])]
        rng = np.random.default_rng([config.seed, _LABELS, ann.id])
        w_query[rows] = ann.query_weights(rows.size, rng)
        draw[rows] = rng.random(rows.size)
    du = np.einsum("lk,lk->l", d_undisc[pair_idx], w_query) / sd_undisc[ann_idx]  # (L,)
    dd = np.einsum("lk,lk->l", d_disc[pair_idx], w_query) / sd_disc[ann_idx]
    p_second = np.zeros(n_labels)
    tie = np.zeros(n_labels, bool)
    skipped = np.zeros(n_labels, bool)
    for a, ann in enumerate(annotators):
        rows = np.flatnonzero(ann_idx == a)
        p_second[rows] = ann.preference_probability(dd[rows])
        tie[rows] = np.abs(du[rows]) <= ann.tie  # "<=": even a perfect annotator calls exact equals equal
        if ann.skip > 0:
            score = z_undisc @ ann.weights  # (2P,)
            threshold = np.quantile(score, np.sqrt(ann.skip))  # both below the sqrt(s) quantile: about s of pairs
            p = pair_idx[rows]
            skipped[rows] = np.maximum(score[p], score[n_pairs + p]) < threshold
    label = np.where(draw < p_second, 1.0, 0.0)
    label[tie] = TIE

    gt = teacher_labels(dataset, start0, start1, segment_len, domain, config.teacher_tie_per_step)[pair_idx]
    causes = _disagreement_causes(label, gt, pair_idx, ann_idx, annotators, w_base, d_undisc, d_disc, dd)
    keep = ~skipped
    kinds = {k: sum(a.kind == k for a in annotators) for k in (NORMAL, CARELESS, ADVERSARIAL)}
    meta = dataset_metadata(dataset)
    meta.update({
        "domain": domain,
        "crowd": {**config.to_dict(), "preset": preset},
        "criteria": list(crit.names),
        "criteria_scale": scale.tolist(),
        "crowd_truth": {
            "n_skipped": int(skipped.sum()),
            "annotator_kinds": kinds,
            "annotators": [a.to_json() for a in annotators],
            "disagreement": _cause_summary(causes[keep]),
        },
    })
    return PreferencePool(
        start0=start0[pair_idx][keep], start1=start1[pair_idx][keep], label=label[keep].astype(np.float32),
        segment_len=int(segment_len), annotator=ann_idx[keep], query_order=query[keep], pair_id=pair_idx[keep],
        gt_label=gt[keep], annotator_type=np.array([annotators[a].type for a in ann_idx[keep]], dtype=np.int64),
        corrupted=np.zeros(int(keep.sum()), bool), p_second=p_second[keep].astype(np.float32), metadata=meta,
    )


def _disagreement_causes(label: np.ndarray, gt: np.ndarray, pair_idx: np.ndarray, ann_idx: np.ndarray,
                         annotators: list[Annotator], w_base: np.ndarray, d_undisc: np.ndarray, d_disc: np.ndarray,
                         dd: np.ndarray) -> np.ndarray:
    """(L,) index into CAUSES of why each non-tie label disagrees with a non-tie teacher label; -1 otherwise.

    The first cause that already explains the disagreement wins: the annotator's kind, its noiseless type
    preference (own weights, undiscounted), then myopia (own weights, discounted), then inconsistency (the query's
    jittered and drifted weights), else the Boltzmann draw or a mistake (`noise`).
    """
    out = np.full(label.shape, -1, dtype=np.int64)
    wrong = (label != TIE) & (gt != TIE) & (label != gt)
    gt_sign = np.where(gt == 1.0, 1.0, -1.0)
    base_u = np.einsum("lk,lk->l", d_undisc[pair_idx], w_base[ann_idx])
    base_d = np.einsum("lk,lk->l", d_disc[pair_idx], w_base[ann_idx])
    kind = np.array([annotators[a].kind for a in ann_idx])
    cause = np.select(
        [kind == CARELESS, kind == ADVERSARIAL, base_u * gt_sign <= 0, base_d * gt_sign <= 0, dd * gt_sign <= 0],
        [CAUSES.index("careless"), CAUSES.index("adversarial"), CAUSES.index("type"), CAUSES.index("myopia"),
         CAUSES.index("inconsistency")],
        default=CAUSES.index("noise"),
    )
    out[wrong] = cause[wrong]
    return out


def _cause_summary(causes: np.ndarray) -> dict[str, Any]:
    n = int((causes >= 0).sum())
    counts = {c: int((causes == i).sum()) for i, c in enumerate(CAUSES)}
    shares = {c: (counts[c] / n if n else 0.0) for c in CAUSES}
    return {"n_disagreements": n, "counts": counts, "shares": shares, "type_share": shares["type"],
            "noise_share": 1.0 - shares["type"] if n else 0.0}


def disagreement_sources(pool: PreferencePool) -> dict[str, Any]:
    """Why the simulated labels disagree with the task-reward teacher: counts and shares per cause.

    `type_share` is the share of disagreements the annotators' noiseless latent types already explain;
    `noise_share` the rest (myopia, inconsistency, Boltzmann noise and mistakes, careless, adversarial).
    These describe the crowd's own labels, recorded when the pool was simulated (before any aggregation or
    corruption); a corrupted pool also gets `after_corruption`: its current disagreements and how many of them
    are flipped labels. A pool that was not simulated raises.
    """
    truth = pool.metadata.get("crowd_truth", {}).get("disagreement")
    if truth is None:
        raise PrefMoEError(f"{pool.source}: not a simulated pool (no crowd_truth in its metadata)")
    out = dict(truth)
    if pool.corrupted is not None and pool.corrupted.any() and pool.gt_label is not None:
        wrong = (pool.label != TIE) & (pool.gt_label != TIE) & (pool.label != pool.gt_label)
        out["after_corruption"] = {"n_disagreements": int(wrong.sum()),
                                   "corrupted": int((wrong & pool.corrupted).sum())}
    return out


# ----------------------------------------------------------------------------- pools
def simulate_pool(dataset: OfflineDataset, config: CrowdConfig, n_pairs: int, segment_len: int,
                  sampling: str = "uniform", domain: str | None = None, preset: str | None = None) -> PreferencePool:
    """Sample `n_pairs` pairs from the crowd seed and label them with the crowd."""
    rng = np.random.default_rng([config.seed, _PAIRS])
    start0, start1 = sample_pairs(dataset, n_pairs, segment_len, rng, mode=sampling)
    pool = label_pairs(dataset, start0, start1, segment_len, config, domain=domain, preset=preset)
    pool.metadata["sampling"] = sampling
    return pool


def subsample(pool: PreferencePool, dataset: OfflineDataset, n_annotators: int) -> PreferencePool:
    """The same pairs relabeled by the first `n_annotators` of the simulated crowd that made `pool`.

    The paper's 10 / 25 / 50 / 100 annotator ablation: the crowds are nested, so a smaller crowd holds fewer
    types, and each of its annotators labels more of the same pairs.
    """
    original, preset = pool_crowd(pool)
    config = dataclasses.replace(original, n_annotators=n_annotators,
                                 redundancy=min(original.redundancy, n_annotators))
    ids = pool.pair_ids()
    _, first = np.unique(ids, return_index=True)  # one row per pair, in pair-id order
    out = label_pairs(dataset, pool.start0[first], pool.start1[first], pool.segment_len, config,
                      domain=pool.metadata.get("domain"), preset=preset)
    out.metadata["subsampled_from"] = {"source": pool.source, "n_annotators": original.n_annotators}
    if "sampling" in pool.metadata:
        out.metadata["sampling"] = pool.metadata["sampling"]
    return out


def pool_crowd(pool: PreferencePool) -> tuple[CrowdConfig, str | None]:
    """The crowd configuration (and preset name) a simulated pool records; a pool that was not simulated raises."""
    crowd = dict(pool.metadata.get("crowd") or {})
    if not crowd:
        raise PrefMoEError(f"{pool.source}: not a simulated pool (no crowd configuration in its metadata)")
    preset = crowd.pop("preset", None)
    fields = {f.name for f in dataclasses.fields(CrowdConfig)}
    return CrowdConfig(**{k: v for k, v in crowd.items() if k in fields}), preset


def type_agreement(pool: PreferencePool, dataset: OfflineDataset) -> np.ndarray:
    """(T, T) share of the pool's pairs on which latent types i and j, judged by their noiseless criteria weights
    (the type centroids, no spread, noise, myopia or ties), prefer the same segment; equal scores count as a third
    answer. Types that agree on (nearly) every pair cannot be told apart from labels on this pool, whatever the
    model (`identifiable_groups`). A pool that was not simulated raises."""
    config, _ = pool_crowd(pool)
    domain = pool.metadata.get("domain") or dataset_domain(dataset)
    _, first = np.unique(pool.pair_ids(), return_index=True)
    n = first.size
    crit = segment_criteria(dataset, np.concatenate([pool.start0[first], pool.start1[first]]), pool.segment_len,
                            domain)
    recorded = pool.metadata.get("criteria_scale")  # the scale the labels were made with (const criteria as 1)
    scale = np.asarray(recorded, dtype=np.float64) if recorded is not None else criteria_scale(crit.totals)
    z = crit.totals / np.where(scale == 0.0, 1.0, scale)
    utility = (z[n:] - z[:n]) @ type_centroids(config, len(crit.names)).T  # (P, T) second minus first
    choice = np.where(np.abs(utility) < 1e-9, 0, np.sign(utility))
    return (choice[:, :, None] == choice[:, None, :]).mean(axis=0)


def identifiable_groups(agreement: np.ndarray, threshold: float = 0.98) -> np.ndarray:
    """(T,) a group id per latent type: types joined (transitively) where they agree on at least `threshold` of the
    pairs. The grouping a perfect annotator model could recover from the labels at best."""
    t = agreement.shape[0]
    group = np.arange(t)
    for i in range(t):
        for j in range(i + 1, t):
            if agreement[i, j] >= threshold:
                group[group == group[j]] = group[i]
    return np.unique(group, return_inverse=True)[1].astype(np.int64)
