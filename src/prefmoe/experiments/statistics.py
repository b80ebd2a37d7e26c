"""Statistics the reports share: the bootstrap interval of a mean difference over matched runs."""

from __future__ import annotations

import numpy as np


def bootstrap_ci(diffs: np.ndarray, n_resamples: int = 5000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean of `diffs` (resampling matched pairs)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, diffs.size, size=(n_resamples, diffs.size))
    means = diffs[idx].mean(axis=1)
    return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))
