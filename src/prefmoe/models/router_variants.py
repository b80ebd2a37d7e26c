"""PrefMoE's router variants, each registered under its own model name (issue 19).

A variant is PrefMoE with some ModelConfig router fields set (`model_defaults`, applied by the run over the preset;
the user's overrides still win). `prefmoe` itself stays the paper's router. What each variant changes:

- `prefmoe-router-sharp`: gate temperature 0.25 (the same logits give sharper gates).
- `prefmoe-router-entropy`: a per-segment gate-entropy penalty (0.05) with a 100x stronger balance loss (1.0), so
  segments are pushed to one expert each while the mean gate stays spread.
- `prefmoe-router-switch`: the Switch Transformer's load x importance balance loss instead of Eq. 12.
- `prefmoe-router-stats`: the router reads segment summary statistics (mean and std of the normalized
  observations and actions) instead of the pooled intra-modal features.
- `prefmoe-router-embed`: the router reads the pooled state and action embeddings without the timestep term.
- `prefmoe-router-stats-sharp`: summary statistics and temperature 0.25 together.
- `prefmoe-router-likelihood`: the paper's router, whose gates mix the experts' Bradley-Terry likelihoods per pair
  instead of their scores (`gate_mixes = likelihoods`): each label is explained by one expert's comparison, the
  gate saying which. Mixed scores are one Bradley-Terry model whatever the gates, so the likelihood does not care
  how the score is split among experts; mixed likelihoods are a different model for every routing, and an expert
  is rewarded for the pairs it explains best (the competitive mixture of Jacobs et al. 1991). Each expert's reward
  is then fixed only up to a constant of its own, so it relabels with `population` by default, sum_k pi_k r^k_t
  with pi the running mean of the training batches' gates (`gate_load`); `routed` (each segment's own gates, as
  `prefmoe` reads), `majority` and `expert-k` are the other choices (`prefmoe relabel --reward`).
- `prefmoe-router-likelihood-sharp`: mixed likelihoods with gate temperature 0.25. With the paper's temperature the
  likelihood variant's gates sharpen slowly on the `types` / `by-content` crowd (routing MI 0.01 at epoch 3, 0.05 by
  epoch 15), so early stopping ends its runs before they route; the sharper gates route from the first epochs
  (0.13 at epoch 3 on the same seed: docs/results/router-cpu).

The other two mechanisms (`router_lr_scale`, `gate_noise`) are fields without a name: at 30x the learning rate or
with N(0, 1) logit noise the router sent every segment of the planted feature switch to one expert (routing MI
0.000 in every seed tried; docs/results/router-cpu).
"""

from __future__ import annotations

from typing import Any

from prefmoe.models.base import register_model
from prefmoe.models.expert_rewards import POPULATION
from prefmoe.models.prefmoe import PrefMoE

ROUTER_VARIANTS: dict[str, dict[str, Any]] = {
    "prefmoe-router-sharp": {"router_temperature": 0.25},
    "prefmoe-router-entropy": {"gate_entropy_coef": 0.05, "balance_coef": 1.0},
    "prefmoe-router-switch": {"balance_form": "switch"},
    "prefmoe-router-stats": {"router_input": "stats"},
    "prefmoe-router-embed": {"router_input": "embed"},
    "prefmoe-router-stats-sharp": {"router_input": "stats", "router_temperature": 0.25},
    "prefmoe-router-likelihood": {"gate_mixes": "likelihoods"},
    "prefmoe-router-likelihood-sharp": {"gate_mixes": "likelihoods", "router_temperature": 0.25},
}


for _name, _fields in ROUTER_VARIANTS.items():
    register_model(_name)(type(f"PrefMoE[{_name}]", (PrefMoE,), {
        "model_defaults": dict(_fields),
        "default_reward": POPULATION if _fields.get("gate_mixes") == "likelihoods" else None,
        "__doc__": f"PrefMoE with {', '.join(f'{k} = {v}' for k, v in _fields.items())} (see the module docstring).",
        "__module__": __name__,
    }))
