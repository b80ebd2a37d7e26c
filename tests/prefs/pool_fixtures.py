"""Small pools on the toy dataset, shared by the pool tests."""

from __future__ import annotations

import numpy as np

from prefmoe.data.dataset import OfflineDataset
from prefmoe.prefs.pool import PreferencePool, dataset_metadata
from prefmoe.prefs.sampling import sample_pairs


def make_pool(dataset: OfflineDataset, n_pairs: int = 60, segment_len: int = 10, redundancy: int = 1,
              n_annotators: int = 6, seed: int = 0, ground_truth: bool = True) -> PreferencePool:
    """`n_pairs` pairs, each labeled `redundancy` times by distinct annotators; two annotator types."""
    rng = np.random.default_rng(seed)
    s0, s1 = sample_pairs(dataset, n_pairs, segment_len, rng)
    rows = np.repeat(np.arange(n_pairs), redundancy)
    m = rows.size
    annotator = (np.arange(m) % n_annotators).astype(np.int64)
    label = rng.choice(np.array([0.0, 0.5, 1.0], np.float32), size=m, p=[0.45, 0.1, 0.45])
    gt = rng.choice(np.array([0.0, 0.5, 1.0], np.float32), size=m, p=[0.45, 0.1, 0.45]) if ground_truth else None
    return PreferencePool(
        start0=s0[rows], start1=s1[rows], label=label, segment_len=segment_len, annotator=annotator,
        query_order=np.arange(m, dtype=np.int64) // n_annotators, pair_id=rows.astype(np.int64),
        gt_label=gt, annotator_type=(annotator % 2) if ground_truth else None,
        corrupted=np.zeros(m, bool) if ground_truth else None,
        p_second=rng.uniform(0, 1, size=m).astype(np.float32) if ground_truth else None,
        metadata={**dataset_metadata(dataset), "crowd": {"preset": "test", "seed": seed}},
    )
