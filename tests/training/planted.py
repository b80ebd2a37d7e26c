"""Synthetic datasets and pools with a planted preference structure (for the planted reward-model tests)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.data.dataset import OfflineDataset
from prefmoe.prefs.pool import PreferencePool
from prefmoe.training.metrics import evaluate_reward_model
from prefmoe.training.run import train_reward_model

N_TRAIN = 600
"""Training pairs of a planted test; as many more are its test pairs."""


def episodes_dataset(obs: np.ndarray, act: np.ndarray) -> OfflineDataset:
    """A dataset of equal-length episodes from (E, L, obs_dim) observations and (E, L, act_dim) actions."""
    n_episodes, length, _ = obs.shape
    n = n_episodes * length
    timeouts = np.zeros(n, bool)
    timeouts[length - 1::length] = True
    o = obs.reshape(n, -1).astype(np.float32)
    return OfflineDataset(observations=o, actions=act.reshape(n, -1).astype(np.float32),
                          rewards=np.zeros(n, np.float32), next_observations=o, terminals=np.zeros(n, bool),
                          timeouts=timeouts, source="planted")


def _segment_sums(x: np.ndarray, starts: np.ndarray, seg: int) -> np.ndarray:
    return x[starts[:, None] + np.arange(seg)[None, :]].sum(axis=1)


OBS_NOISE, OFFSET = 0.3, 1.0  # feature: obs[..., 0] near +-OFFSET


def two_criteria(n_pairs: int = 600, seg: int = 20, n_episodes: int = 60, length: int = 40, seed: int = 0
                 ) -> tuple[OfflineDataset, PreferencePool]:
    """Labels whose criterion depends on a binary feature of the pair's segments.

    Even episodes have obs[..., 0] near +1, odd ones near -1 (the feature); both segments of a pair come from
    episodes with the same feature. Where it is +1 the segment with the larger sum of action[0] is preferred,
    where it is -1 the smaller. The feature is stored as `annotator_type` so routing AMI reads it.
    """
    rng = np.random.default_rng(seed)
    sign = np.where(np.arange(n_episodes) % 2 == 0, 1.0, -1.0)
    obs = rng.normal(scale=OBS_NOISE, size=(n_episodes, length, 4))
    obs[..., 0] += OFFSET * sign[:, None]
    ds = episodes_dataset(obs, rng.uniform(-1, 1, size=(n_episodes, length, 2)))
    e0 = rng.integers(0, n_episodes, n_pairs)
    e1 = (e0 + 2 * rng.integers(1, n_episodes // 2, n_pairs)) % n_episodes  # same parity: same feature
    s0 = e0 * length + rng.integers(0, length - seg + 1, n_pairs)
    s1 = e1 * length + rng.integers(0, length - seg + 1, n_pairs)
    c0, c1 = _segment_sums(ds.actions[:, 0], s0, seg), _segment_sums(ds.actions[:, 0], s1, seg)
    feature = (sign[e0] > 0).astype(np.int64)
    label = (np.where(feature == 1, c1 - c0, c0 - c1) > 0).astype(np.float32)
    pool = PreferencePool(start0=s0.astype(np.int64), start1=s1.astype(np.int64), label=label, segment_len=seg,
                          pair_id=np.arange(n_pairs), annotator_type=feature)
    return ds, pool


def smoothness(n_pairs: int = 600, seg: int = 16, n_episodes: int = 60, length: int = 40, seed: int = 0
               ) -> tuple[OfflineDataset, PreferencePool]:
    """Labels that prefer the segment with the smaller sum of squared action differences.

    Actions are +-1 Markov chains with a per-episode switch rate, so every step's marginal (s_t, a_t) is the same
    in smooth and jerky episodes and observations are constant: no per-step reward can tell the two apart.
    """
    rng = np.random.default_rng(seed)
    p_switch = rng.uniform(0.05, 0.6, n_episodes)
    flips = rng.random((n_episodes, length, 2)) < p_switch[:, None, None]
    first = rng.choice([-1.0, 1.0], size=(n_episodes, 1, 2))
    act = first * np.cumprod(np.where(flips, -1.0, 1.0), axis=1)
    ds = episodes_dataset(np.zeros((n_episodes, length, 4)), act)
    starts = ds.segment_starts(seg)
    s0, s1 = rng.choice(starts, 3 * n_pairs), rng.choice(starts, 3 * n_pairs)
    jerk = (np.diff(ds.actions, axis=0) ** 2).sum(axis=1)  # (N - 1,) squared change into the next step
    j0, j1 = _segment_sums(jerk, s0, seg - 1), _segment_sums(jerk, s1, seg - 1)
    keep = np.flatnonzero(j0 != j1)[:n_pairs]
    pool = PreferencePool(start0=s0[keep], start1=s1[keep], label=(j1[keep] < j0[keep]).astype(np.float32),
                          segment_len=seg, pair_id=np.arange(keep.size))
    return ds, pool


def action_sum_pool(dataset: OfflineDataset, n_pairs: int = 200, seg: int = 10, seed: int = 0,
                    noise: float = 0.0) -> PreferencePool:
    """Pairs labeled by the larger sum of action[0] (near-equal sums are ties), with crowd-style ground truth.

    `noise` flips that share of the non-tie labels (recorded in `corrupted`); `gt_label` holds the clean label,
    `annotator` / `annotator_type` alternate over 4 annotators of 2 types, `p_second` the flip model's probability.
    """
    rng = np.random.default_rng(seed)
    starts = dataset.segment_starts(seg)
    s0, s1 = rng.choice(starts, n_pairs), rng.choice(starts, n_pairs)
    gap = _segment_sums(dataset.actions[:, 0], s1, seg) - _segment_sums(dataset.actions[:, 0], s0, seg)
    gt = np.where(np.abs(gap) < 0.05, 0.5, (gap > 0).astype(np.float64)).astype(np.float32)
    flip = (rng.random(n_pairs) < noise) & (gt != 0.5)
    label = np.where(flip, 1.0 - gt, gt).astype(np.float32)
    annotator = np.arange(n_pairs, dtype=np.int64) % 4
    p_second = np.where(gt == 1.0, 1 - noise, noise).astype(np.float32)
    return PreferencePool(start0=s0, start1=s1, label=label, segment_len=seg, annotator=annotator,
                          pair_id=np.arange(n_pairs), gt_label=gt, annotator_type=annotator % 2, corrupted=flip,
                          p_second=np.where(gt == 0.5, np.nan, p_second).astype(np.float32))


def style_groups(styles: np.ndarray, group: np.ndarray, beta: np.ndarray, n_pairs: int = 600, seg: int = 10,
                 n_episodes: int = 60, length: int = 40, seed: int = 0) -> tuple[OfflineDataset, PreferencePool]:
    """Annotator groups that value the same task and different style criteria of the same content.

    The task is the segment's sum of obs[..., 0], the two style criteria the sums of action[0] and action[1]. Every
    pair is drawn alike and labeled by one annotator drawn uniformly; annotator a belongs to group `group[a]`, whose
    criterion is d = dtask / std + styles[group] . dstyle / std (`styles` (G, 2)), and labels Boltzmann with
    P[second] = sigmoid(beta[a] * d / std(d)), recorded in `p_second` (the pool's Bayes ceiling). The task's own
    preference is `gt_label`, the group `annotator_type`.
    """
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n_episodes, length, 4))
    ds = episodes_dataset(obs, rng.uniform(-1, 1, size=(n_episodes, length, 2)))
    starts = ds.segment_starts(seg)
    s0, s1 = rng.choice(starts, n_pairs), rng.choice(starts, n_pairs)
    task = _segment_sums(ds.observations[:, 0], s1, seg) - _segment_sums(ds.observations[:, 0], s0, seg)
    style = np.stack([_segment_sums(ds.actions[:, j], s1, seg) - _segment_sums(ds.actions[:, j], s0, seg)
                      for j in range(2)], axis=1)  # (P, 2)
    annotator = rng.integers(0, len(group), n_pairs)
    g = np.asarray(group)[annotator]
    d = task / task.std() + (np.asarray(styles, dtype=np.float64)[g] * style / style.std(axis=0)).sum(axis=1)
    p_second = 1.0 / (1.0 + np.exp(-np.asarray(beta, dtype=np.float64)[annotator] * d / d.std()))
    label = (rng.random(n_pairs) < p_second).astype(np.float32)
    return ds, PreferencePool(start0=s0, start1=s1, label=label, segment_len=seg, annotator=annotator,
                              pair_id=np.arange(n_pairs), gt_label=(task > 0).astype(np.float32),
                              annotator_type=g, p_second=p_second.astype(np.float32))


def two_groups(n_pairs: int = 600, seg: int = 10, n_annotators: int = 16, n_episodes: int = 60, length: int = 40,
               beta: float = 4.0, seed: int = 0) -> tuple[OfflineDataset, PreferencePool]:
    """Two annotator groups with opposite style criteria on the same content (`style_groups`).

    Even ids are group 0, odd ids group 1. Both value the task; group 0 also values the sum of action[0] and group 1
    its opposite, each with twice the task's weight, so a reward of content alone cannot predict whether a label
    prefers more or less action[0]. Every annotator labels with the same `beta`.
    """
    return style_groups(np.array([[2.0, 0.0], [-2.0, 0.0]]), np.arange(n_annotators) % 2,
                        np.full(n_annotators, beta), n_pairs, seg, n_episodes, length, seed)


def train_and_test(out: Path, make: Callable[..., tuple[OfflineDataset, PreferencePool]], model: str, epochs: int,
                   lr: float, seed: int = 0, **model_overrides: Any) -> dict[str, Any]:
    """Test-pair metrics of `model` (smoke preset, `epochs` at `lr`, the overrides) trained from `seed` on the first
    N_TRAIN pairs of `make(n_pairs=2 * N_TRAIN)`; the run folder is `out / model`."""
    ds, pool = make(n_pairs=2 * N_TRAIN)
    train, test = pool.select(np.arange(N_TRAIN)), pool.select(np.arange(N_TRAIN, pool.n_labels))
    run = train_reward_model(ds, train, model=model, preset="smoke", out=Path(out) / model, seed=seed, device="cpu",
                             model_overrides=model_overrides, train_overrides={"epochs": epochs, "lr": lr})
    return evaluate_reward_model(run.model, run.config, ds, test, n_shuffles=200)
