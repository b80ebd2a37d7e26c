"""The paper's published numbers, as references for reports: Table 1 (mean, std over five seeds) and the claims of
its ablations (the K ablation, noise retention, the annotator-pool curve).

Transcribed from the LaTeX source of the PrefMoE paper (Table `tab:table1_prefmoe` and the ablation section).
Those runs used D4RL v2 datasets, MetaWorld v2 environments and Uni-RLHF human labels; this package's runs use
locally built datasets and a simulated crowd, so the numbers are a reference point, not a target a run here should
match.
"""

from __future__ import annotations

from dataclasses import dataclass

PUBLISHED_CAVEAT = ("Published numbers are the paper's (Table 1 and its ablations, five seeds): D4RL v2 datasets, "
                    "MetaWorld v2 and Uni-RLHF human labels. Runs here use locally built datasets and a simulated "
                    "crowd, so the two are not directly comparable.")

# task -> model -> (mean, std); model names are this package's registry names.
PUBLISHED_TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "halfcheetah-medium-expert": {"mr": (69.9, 7.4), "rime": (70.1, 5.9), "prefmmt": (79.8, 5.0),
                                  "prefmoe": (83.7, 1.5)},
    "halfcheetah-medium-replay": {"mr": (35.0, 7.9), "rime": (42.4, 6.1), "prefmmt": (47.0, 5.3),
                                  "prefmoe": (56.3, 4.1)},
    "walker2d-medium-expert": {"mr": (96.4, 2.9), "rime": (96.5, 3.4), "prefmmt": (107.2, 2.4),
                               "prefmoe": (108.4, 0.7)},
    "walker2d-medium-replay": {"mr": (68.3, 4.6), "rime": (72.8, 13.7), "prefmmt": (70.4, 2.1),
                               "prefmoe": (79.1, 5.4)},
    "hopper-medium-expert": {"mr": (67.0, 5.7), "rime": (77.3, 4.8), "prefmmt": (81.4, 6.5), "prefmoe": (87.6, 4.3)},
    "hopper-medium-replay": {"mr": (27.5, 4.5), "rime": (44.8, 9.3), "prefmmt": (78.6, 3.2), "prefmoe": (85.8, 2.1)},
    "antmaze-large-play": {"mr": (6.4, 1.5), "rime": (10.4, 2.3), "prefmmt": (36.8, 2.4), "prefmoe": (44.8, 2.2)},
    "antmaze-medium-play": {"mr": (44.8, 4.8), "rime": (51.2, 4.5), "prefmmt": (60.4, 3.4), "prefmoe": (65.1, 3.1)},
    "button-press": {"mr": (66.4, 0.9), "rime": (63.8, 4.2), "prefmmt": (78.6, 1.5), "prefmoe": (81.4, 2.3)},
    "door-open": {"mr": (64.7, 4.8), "rime": (68.6, 5.3), "prefmmt": (80.8, 4.1), "prefmoe": (74.7, 4.4)},
    "drawer-close": {"mr": (60.3, 4.2), "rime": (63.1, 3.8), "prefmmt": (74.8, 3.7), "prefmoe": (78.5, 2.9)},
    "window-close": {"mr": (75.4, 1.2), "rime": (72.8, 2.6), "prefmmt": (74.4, 2.1), "prefmoe": (73.8, 2.4)},
    "sweep-into": {"mr": (46.7, 1.2), "rime": (44.2, 5.8), "prefmmt": (58.2, 1.9), "prefmoe": (64.5, 3.1)},
}

# The paper's printed domain averages. Recomputed from the rows above they agree to 0.1 except PrefMoE's Gym
# average: its six rows average 83.5, the paper prints 84.3. Reports recompute averages from runs, never use these.
PUBLISHED_AVERAGES: dict[str, dict[str, tuple[float, float]]] = {
    "locomotion": {"mr": (60.7, 5.2), "rime": (67.3, 7.2), "prefmmt": (77.4, 3.8), "prefmoe": (84.3, 3.0)},
    "antmaze": {"mr": (25.6, 3.2), "rime": (30.8, 3.4), "prefmmt": (48.6, 3.0), "prefmoe": (55.0, 2.7)},
    "metaworld": {"mr": (62.7, 2.5), "rime": (62.5, 4.3), "prefmmt": (73.4, 2.7), "prefmoe": (74.6, 3.0)},
}


def published(task: str, model: str) -> tuple[float, float] | None:
    """(mean, std) the paper printed for this task and model, or None where it printed none."""
    return PUBLISHED_TABLE1.get(task, {}).get(model)


@dataclass(frozen=True)
class PublishedClaim:
    """One ablation claim of the paper: a statistic of the D4RL Gym-average policy score over the values of one
    setting, for one model (two for a gap between models). `claims` computes the statistic from a sweep."""

    name: str
    """The claim in a few words, as reports state it."""
    setting: str
    """The ablated field (`experts`, `flip_rate`, `subsample`)."""
    statistic: str
    """`difference` (the score at values[1] minus at values[0]), `retention` (at values[1] over at values[0]),
    `retention_gap` (the first model's retention minus the second's) or `slope` (the least-squares change per
    `step` of the setting over every value in `values`)."""
    models: tuple[str, ...]
    values: tuple[float, ...]
    paper: float | None
    """The paper's number; None where it states only a direction (`direction`)."""
    direction: int
    """The sign the paper claims against the statistic's null (0 for a difference or a slope, 1 for a retention):
    +1 above, -1 below, 0 no change."""
    step: float = 1.0


FLIPS = (0.0, 0.1, 0.2, 0.3)
PUBLISHED_CLAIMS: tuple[PublishedClaim, ...] = (
    PublishedClaim("K = 2 minus K = 1", "experts", "difference", ("prefmoe",), (1, 2), 4.2, +1),
    PublishedClaim("K = 4 minus K = 2", "experts", "difference", ("prefmoe",), (2, 4), 2.7, +1),
    PublishedClaim("PrefMoE retention at flip +0.3", "flip_rate", "retention", ("prefmoe",), (0.0, 0.3), 0.88, -1),
    PublishedClaim("PrefMMT retention at flip +0.3", "flip_rate", "retention", ("prefmmt",), (0.0, 0.3), 0.74, -1),
    PublishedClaim("PrefMoE minus PrefMMT retention at flip +0.3", "flip_rate", "retention_gap",
                   ("prefmoe", "prefmmt"), (0.0, 0.3), 0.88 - 0.74, +1),
    PublishedClaim("PrefMoE change per +0.1 flip", "flip_rate", "slope", ("prefmoe",), FLIPS, -3.4, -1, 0.1),
    PublishedClaim("PrefMMT change per +0.1 flip", "flip_rate", "slope", ("prefmmt",), FLIPS, -6.8, -1, 0.1),
    PublishedClaim("RIME-offline change per +0.1 flip", "flip_rate", "slope", ("rime",), FLIPS, -2.5, -1, 0.1),
    PublishedClaim("PrefMoE at 100 minus at 10 annotators", "subsample", "difference", ("prefmoe",), (10, 100),
                   None, 0),
    PublishedClaim("PrefMMT at 100 minus at 10 annotators", "subsample", "difference", ("prefmmt",), (10, 100),
                   None, -1),
    PublishedClaim("RIME-offline at 100 minus at 10 annotators", "subsample", "difference", ("rime",), (10, 100),
                   None, -1),
    PublishedClaim("MR at 100 minus at 10 annotators", "subsample", "difference", ("mr",), (10, 100), None, -1),
)
"""The ablation section's claims (Gym average, policy score, five seeds): the K gains (+4.2, +2.7; the +6.9 in all
it also states is their sum, so it is no claim of its own);
noise retention at +0.3 (PrefMoE 88%, PrefMMT 74%) and the loss per +0.1 (PrefMoE 3.4, PrefMMT 6.8, RIME-offline
2.5); over 10 to 100 annotators PrefMoE "nearly insensitive", PrefMMT degrading most, MR and RIME-offline
modestly (no numbers printed)."""
