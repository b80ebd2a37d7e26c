"""One simulated annotator: a latent type (weights over standardized criteria) and its ways of being wrong.

The label model, per query (B-Pref's order, Lee et al. 2021, made scale-free):
1. skip when neither segment is worth judging (both below the annotator's `skip` score quantile);
2. the query's weights are the annotator's own weights plus per-query jitter plus a slow random-walk drift along
   its query order (so the same pair asked twice can get different answers);
3. "equal" when the undiscounted score difference is at most `tie` standard deviations of the annotator's score
   differences (equal overrides mistakes);
4. P[second] = sigmoid(beta * dS / std(dS)) on the myopically discounted score (beta <= 0: perfectly rational);
5. a mistake flips the label with probability `mistake`; careless annotators answer uniformly at random,
   adversarial ones reverse their preference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

NORMAL = "normal"
CARELESS = "careless"
ADVERSARIAL = "adversarial"
KINDS = (NORMAL, CARELESS, ADVERSARIAL)


@dataclass(frozen=True, eq=False)  # eq=False: compare annotators by id, not by their weight arrays
class Annotator:
    """A simulated annotator's fixed traits (its per-query randomness is drawn when it labels)."""

    id: int
    """Position in the crowd's fixed generation order; pools of N annotators hold ids 0..N-1."""
    type: int
    """Latent type: the centroid its weights were drawn around."""
    kind: str
    """`normal`, `careless` (uniform random labels) or `adversarial` (reversed preferences)."""
    weights: np.ndarray  # (K,) over standardized criteria; weights[0] (task) is positive for every type
    beta: float
    """Rationality on the standardized score difference; <= 0 means perfectly rational."""
    gamma: float
    """Myopic discount: step t of T counts gamma^(T-1-t)."""
    mistake: float
    """Probability of flipping the (non-tie) label."""
    tie: float
    """Says "equal" when |dS| / std(dS) is at most this."""
    skip: float
    """Target fraction of skipped queries (both segments below the sqrt(skip) quantile of its scores)."""
    jitter: float
    """Standard deviation of the per-query noise added to the style weights."""
    drift: float
    """Standard deviation of the style weights' random-walk drift reached at the end of its queries."""

    def preference_probability(self, z: np.ndarray) -> np.ndarray:
        """(L,) P[second preferred | not a tie] for standardized discounted score differences z (L,)."""
        if self.kind == CARELESS:
            return np.full(z.shape, 0.5)
        if self.beta <= 0:
            p = np.where(z > 0, 1.0, np.where(z < 0, 0.0, 0.5))
        else:
            p = 1.0 / (1.0 + np.exp(-np.clip(self.beta * z, -60.0, 60.0)))
        p = (1.0 - self.mistake) * p + self.mistake * (1.0 - p)
        return 1.0 - p if self.kind == ADVERSARIAL else p

    def query_weights(self, n_queries: int, rng: np.random.Generator) -> np.ndarray:
        """(Q, K) the weights it applies at its queries 0..Q-1: own weights + drift walk + per-query jitter.

        The task weight (column 0) stays fixed: drift and jitter change style, not whether progress matters.
        """
        k = self.weights.shape[0]
        w = np.broadcast_to(self.weights, (n_queries, k)).copy()
        style = np.zeros((n_queries, k - 1))
        if self.drift > 0 and n_queries > 1:
            steps = rng.normal(0.0, self.drift / np.sqrt(n_queries - 1), size=(n_queries - 1, k - 1))
            style[1:] = np.cumsum(steps, axis=0)
        if self.jitter > 0:
            style += rng.normal(0.0, self.jitter, size=style.shape)
        w[:, 1:] += style
        return w

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "type": self.type, "kind": self.kind, "beta": self.beta,
                "weights": [round(float(x), 6) for x in self.weights]}
