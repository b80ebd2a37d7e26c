"""ModelConfig: the architecture of a reward model; MODEL_PRESETS are data, not code branches."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from prefmoe.config_base import ConfigDict
from prefmoe.models.router import BALANCE_LOSSES

ACTIVATIONS = ("relu", "gelu", "leaky_relu")
ROUTER_INPUTS = ("intra", "embed", "stats")
GATE_MIXES = ("scores", "likelihoods")
BALANCE_FORMS = tuple(BALANCE_LOSSES)


@dataclass(frozen=True)
class ModelConfig(ConfigDict):
    width: int = 64
    """Token width d of the transformer models (state, action and interleaved tokens)."""
    heads: int = 4
    """Attention heads of every self- and cross-attention block (width must be divisible by it)."""
    intra_layers: int = 1
    """L_intra: causal self-attention blocks of each intra-modal encoder (PrefMMT, PrefMoE)."""
    inter_layers: int = 1
    """L_inter: layers of the inter-modal encoder, each with both cross-attention pathways (PrefMMT, PrefMoE)."""
    pt_layers: int = 1
    """Causal self-attention blocks of the Preference Transformer (its official run uses 1)."""
    mlp_ratio: int = 4
    """Feed-forward hidden width of every block, as a multiple of `width` (GPT-2: 4)."""
    inter_ffn_hidden: int = 0
    """Feed-forward hidden width of the inter-modal blocks; 0 means mlp_ratio * width (prefmmt-wide sets it)."""
    dropout: float = 0.1
    """Dropout on the embeddings and residual branches (PT's official run: 0.1)."""
    attn_dropout: float | None = None
    """Dropout on the attention weights; None means `dropout` (PT's official run: 0.1 for both). Above 0 it costs
    far more than its share on a CPU: torch's fused attention kernel needs it 0, else training runs the unfused
    math path (docs/performance.md)."""
    activation: str = "relu"
    """Feed-forward activation of the transformer blocks: relu (as in PT), gelu (GPT-2) or leaky_relu."""
    experts: int = 4
    """K, the number of expert inter-modal encoders (PrefMoE and prefmoe-uniform)."""
    router_dim: int = 128
    """d_r, the width of the router's context vector c(sigma) and of its hidden layer."""
    balance_coef: float = 1e-2
    """lambda, the weight of the load-balance loss L_bal in PrefMoE's aux_loss."""
    weighted_sum: bool = True
    """PT: score by the preference attention layer's weighted sum z_t (the paper); False scores by mean r_t."""
    max_timestep: int = 50
    """Largest timestep the learned timestep embedding holds: the segment (and relabeling window) length."""
    mr_hidden: int = 256
    """Hidden width of the Markovian MLP reward model."""
    mr_layers: int = 3
    """Hidden layers of the Markovian MLP reward model."""
    annotators: int = 0
    """Rows of an annotator-aware model's membership table: the distinct annotator ids of its training labels
    (set from the pool by the run; labels of other annotators use the population mixture)."""
    membership_lr_scale: float = 100.0
    """Learning-rate multiplier of the membership logits (prefmoe-annotator): AdamW moves a parameter by about
    lr per step, so at the network's lr the logits of a 500-step run could not leave their initial value."""
    membership_init: float = 1.0
    """Standard deviation of the membership logits' random initialization (prefmoe-annotator): breaks the
    symmetry between experts, which otherwise all fit the majority criterion."""
    membership_entropy: float = 0.0
    """Weight of the label-weighted mean entropy of the annotators' memberships in the aux loss
    (prefmoe-annotator): above 0 it pushes each annotator to one expert."""
    annotator_rationality: bool = False
    """Learn a rationality beta_a per annotator (prefmoe-annotator): P = sum_k q_a(k) sigmoid(beta_a Delta_k), with
    the label-weighted mean of log beta_a held at 0 (beta = 1 for an unknown annotator). An annotator who holds a
    group's criterion but labels more noisily then joins that group's expert instead of taking one of its own."""
    membership_em_start: int = 0
    """prefmoe-annotator: 0 learns the memberships by gradient only; E >= 1 also starts every epoch from the E-th
    on with an EM step: q_a = the posterior of a's training labels over the experts (prior pi), an expert that no
    annotator holds then taking the annotator its own expert explains worst (training.membership_em)."""
    router_input: str = "intra"
    """What PrefMoE's router pools into c(sigma): `intra` (the paper: the intra-modal features x~S + x~A),
    `embed` (the state and action embeddings without the timestep term) or `stats` (mean and std over the
    segment's steps of the normalized observations and the actions)."""
    router_temperature: float = 1.0
    """tau in g = softmax(logits / tau): below 1 the same logits give sharper gates."""
    router_lr_scale: float = 1.0
    """Learning-rate multiplier of the router's parameters (PrefMoE)."""
    gate_noise: float = 0.0
    """Standard deviation of Gaussian noise added to the router's logits while training (off at evaluation)."""
    balance_form: str = "squared"
    """L_bal: `squared` (the paper's sum_k (mean g_k - 1/K)^2, Eq. 12) or `switch` (K sum_k f_k P_k, f_k the
    share of segments whose argmax is k, P_k the mean gate; Switch Transformer's load x importance)."""
    gate_entropy_coef: float = 0.0
    """Weight of the mean per-segment gate entropy mean_i H(g_i) in PrefMoE's aux loss: above 0 it pushes each
    segment to one expert (with L_bal keeping the mean gate spread, that raises the routing mutual information)."""
    gate_mixes: str = "scores"
    """What PrefMoE's gates mix: `scores` (the paper, Eqs. 10-11: rho = sum_k g_k rho_k, one Bradley-Terry model
    of one reward) or `likelihoods` (a pair is labeled by one expert's Bradley-Terry model, chosen with the mean of
    its two segments' gates: P = sum_k g_k(pair) sigmoid(rho_k(sigma_1) - rho_k(sigma_0)), the competitive
    mixture of Jacobs et al. 1991). A mixture of likelihoods fixes each expert's reward only up to a constant of
    its own, so the named variant `prefmoe-router-likelihood` relabels with one weighting of the experts for every
    segment (`population`: the running mean training gate; prefmoe.models.expert_rewards); `prefmoe` with the
    field set by hand keeps the routed sums sum_k g_k(sigma) r^k_t."""

    later_fields: ClassVar[dict[str, Any]] = {"annotators": 0, "membership_lr_scale": 100.0, "membership_init": 1.0,
                                              "membership_entropy": 0.0, "annotator_rationality": False,
                                              "membership_em_start": 0, "router_input": "intra",
                                              "router_temperature": 1.0, "router_lr_scale": 1.0, "gate_noise": 0.0,
                                              "balance_form": "squared", "gate_entropy_coef": 0.0,
                                              "gate_mixes": "scores"}
    """Added with prefmoe-annotator and the router variants: left out of `to_dict` at their defaults, so earlier
    run configs stay valid."""

    choices: ClassVar[dict[str, Any]] = {"activation": ACTIVATIONS, "router_input": ROUTER_INPUTS,
                                         "balance_form": BALANCE_FORMS, "gate_mixes": GATE_MIXES}

    def validate(self) -> None:
        for name in ("width", "inter_layers", "pt_layers", "mlp_ratio", "experts", "router_dim", "max_timestep",
                     "mr_hidden", "mr_layers"):
            self.require(getattr(self, name) >= 1, name, "at least 1")
        self.require(self.heads >= 1 and self.width % max(self.heads, 1) == 0, "heads", "at least 1, dividing width")
        for name in ("intra_layers", "inter_ffn_hidden", "balance_coef", "annotators", "membership_init",
                     "membership_entropy", "gate_noise", "gate_entropy_coef", "membership_em_start"):
            self.require(getattr(self, name) >= 0, name, "at least 0")
        for name in ("dropout", "attn_dropout"):
            value = getattr(self, name)
            self.require(value is None or 0 <= value < 1, name, "in [0, 1)")
        for name in ("membership_lr_scale", "router_temperature", "router_lr_scale"):
            self.require(getattr(self, name) > 0, name, "above 0")

    @property
    def inter_hidden(self) -> int:
        """Feed-forward hidden width of the inter-modal blocks."""
        return self.inter_ffn_hidden or self.mlp_ratio * self.width


# max_timestep is the segment length of the preset; the paper uses 200 (MetaWorld 100, which fits in 200).
# The cpu preset turns attention-weight dropout off (residual dropout stays 0.1), a modelling decision made for
# speed: with it on, torch's CPU attention runs unfused and PrefMoE (K = 4) trains ~1.8x slower (53 vs 97 pairs/s,
# 1 thread, same run; docs/performance.md), too slow for 2,000 pairs in 10 minutes on 2 cores.
MODEL_PRESETS: dict[str, ModelConfig] = {
    "smoke": ModelConfig(width=32, heads=2, intra_layers=1, inter_layers=1, pt_layers=1, max_timestep=20),
    "cpu": ModelConfig(width=64, heads=4, intra_layers=1, inter_layers=1, pt_layers=1, max_timestep=50,
                       attn_dropout=0.0),
    "paper": ModelConfig(width=256, heads=4, intra_layers=3, inter_layers=3, pt_layers=1, max_timestep=200),
}


def model_preset(name: str) -> ModelConfig:
    """MODEL_PRESETS[name] (ModelConfig.from_preset)."""
    return ModelConfig.from_preset(MODEL_PRESETS, name, "model preset")
