"""The interface every reward model implements, and the registry that builds them by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from prefmoe.errors import PrefMoEError
from prefmoe.models.normalizer import ObservationNormalizer

if TYPE_CHECKING:
    from prefmoe.models.config import ModelConfig


@dataclass
class RewardOutput:
    rewards: torch.Tensor  # (B, T) per-step reward r_t, 0 at padded steps
    score: torch.Tensor  # (B,) segment score rho (sum or mean of per-step outputs, per the model)
    aux_loss: torch.Tensor  # () added to the Bradley-Terry loss (lambda * L_bal for PrefMoE, else 0)
    gates: torch.Tensor | None = None  # (B, K) routing weights g(sigma), PrefMoE only
    expert_scores: torch.Tensor | None = None  # (K, B) every expert's segment score rho_k (mixtures of experts)
    context: torch.Tensor | None = None  # (B, d_r) the router's context vector c(sigma) (PrefMoE; d_r = 0: none)


def pair_logits(score: torch.Tensor) -> torch.Tensor:
    """(B,) log-odds that the second segment is preferred, from the (2B,) scores of [first..., second...]."""
    b = score.shape[0] // 2
    return score[b:] - score[:b]


def mixture_pair_logits(log_weights: torch.Tensor, log_odds: torch.Tensor) -> torch.Tensor:
    """(B,) log P / (1 - P) of a mixture of Bradley-Terry experts, P = sum_k w_k sigmoid(z_k), from each label's
    log weights (B, K) and each expert's log-odds of the second segment z (B, K), in log-sum-exp form (finite for
    any gap; with one expert it is z itself)."""
    log_p1 = torch.logsumexp(log_weights + F.logsigmoid(log_odds), dim=-1)  # (B,) log P(y = 1)
    log_p0 = torch.logsumexp(log_weights + F.logsigmoid(-log_odds), dim=-1)  # (B,) log P(y = 0)
    return log_p1 - log_p0


def preference_loss(output: RewardOutput, labels: torch.Tensor, logits: torch.Tensor | None = None) -> torch.Tensor:
    """The training objective of a single reward model: BT loss plus the model's own auxiliary term.

    `logits` (B,), the model's `pair_logits` where its likelihood is not sigmoid(rho_1 - rho_0) (a mixture of
    Bradley-Terry experts; default: the score gap); soft-target cross-entropy on them is
    -[y log P + (1 - y) log(1 - P)] for P = sigmoid, in the log-sum-exp form that is finite for any gap.
    """
    logits = pair_logits(output.score) if logits is None else logits
    return F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype)) + output.aux_loss


class RewardModel(nn.Module):
    """A reward model over segments.

    forward(observations (B, T, obs_dim) raw, actions (B, T, act_dim), timesteps (B, T) long in 1..T with 0 for
    padding, mask (B, T) bool True at real steps) -> RewardOutput. A preference pair is scored by one forward
    over the 2B segments of the batch (first segments then second segments).

    Observations are normalized inside the model by `self.normalizer` (fitted on the dataset with
    `fit_normalizer`, stored as buffers so it is part of the state dict and of every checkpoint).

    Hooks whose defaults describe a single Bradley-Terry reward (override them to change that):
    `pair_logits` (the label likelihood, possibly depending on who labeled), `preference_loss` (the training
    objective of a batch), `shuffles` / `forward_blocks` (models whose members each train on their own shuffle of
    the pairs), `optimizer_groups` (parameters with their own learning-rate scale), `gradient_groups` (named parts
    whose gradient norms training records),
    `fit_annotators` / `memberships` (annotator-aware models: `uses_annotators`),
    and `reward_choices` / `choose_reward` (models that hold several rewards a dataset may be relabeled with).
    """

    markovian: ClassVar[bool] = False  # True when r_t depends on (s_t, a_t) only (relabel per transition)
    default_readout: ClassVar[str] = "window"
    """The relabel readout (prefmoe.relabel.relabel.READOUTS) this model's rewards are read with where a run names
    none. Set from the readout sweep (docs/results/readout-cpu/, its `## Readout choice`): `window` had the best
    mean IQL score over the sequence models and tasks, so it is every sequence model's default but where a model's
    own best beat it with a 95% interval above 0 (a subclass sets that one). Runs before 2026-12-25 read every model
    with `last`; their records say so. A Markovian model has no readout."""
    uses_annotators: ClassVar[bool] = False
    """True when the likelihood of a label depends on its annotator: the run sizes `config.annotators` from the
    training pool and calls `fit_annotators` with its annotator ids."""
    model_defaults: ClassVar[dict[str, Any]] = {}
    """ModelConfig fields this model name stands for (a named router variant of PrefMoE): a run applies them over
    the preset, and the user's overrides over them; the resolved config then holds them."""
    train_defaults: ClassVar[dict[str, Any]] = {}
    """TrainConfig fields this model needs (an ensemble's optimizer), applied over the preset the same way
    (`training.rime.model_train_config`)."""
    label_filter: ClassVar[str | None] = None
    """Name of the per-epoch label filter of prefmoe.training.rime that chooses the training pairs (None: all)."""
    default_reward: ClassVar[str | None] = None
    """The reward a model that holds several relabels with where a run names none (`reward_choices()[0]`); None
    for a model that holds one."""
    reward_choice: str | None = None
    """The reward `rewards`, `score` and relabeling read, among `reward_choices()` (None: the model's only one)."""

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.config = config
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.normalizer = ObservationNormalizer(obs_dim)

    def fit_normalizer(self, observations: torch.Tensor | object) -> None:
        """Fit the observation normalizer on the dataset's observations (N, obs_dim)."""
        self.normalizer.fit(observations)

    def check_inputs(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                     mask: torch.Tensor) -> None:
        """Shape checks only (no device sync): a dataset of the wrong task, or windows longer than the timestep
        embedding, fail here with a readable message."""
        if observations.ndim != 3 or observations.shape[-1] != self.obs_dim:
            raise PrefMoEError(
                f"{type(self).__name__}: observations must be (B, T, {self.obs_dim}), got {tuple(observations.shape)}"
            )
        if actions.ndim != 3 or actions.shape[-1] != self.act_dim:
            raise PrefMoEError(
                f"{type(self).__name__}: actions must be (B, T, {self.act_dim}), got {tuple(actions.shape)}"
            )
        bt = observations.shape[:2]
        if not self.markovian and bt[1] > self.config.max_timestep:
            raise PrefMoEError(
                f"{type(self).__name__}: segments of {bt[1]} steps exceed max_timestep = {self.config.max_timestep} "
                "of the model's timestep embedding (use a shorter segment or window, or a larger max_timestep)"
            )
        if actions.shape[:2] != bt or timesteps.shape != bt or mask.shape != bt:
            raise PrefMoEError(
                f"{type(self).__name__}: observations {tuple(observations.shape)}, actions {tuple(actions.shape)}, "
                f"timesteps {tuple(timesteps.shape)} and mask {tuple(mask.shape)} disagree on (B, T)"
            )

    def last_step_rewards(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
        """(B,) the per-step reward at each window's last position: what relabeling assigns to a transition.

        Exact for causal windows: the output at position t depends on steps <= t only (for PrefMoE also on the
        window's gates g, which the router computes once over the window's real steps).
        """
        return self(observations, actions, timesteps, mask).rewards[:, -1]

    def pair_logits(self, output: RewardOutput, annotators: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) log-odds that each label prefers its second segment, from the forward over its 2B segments.

        `annotators` (B,) holds each label's annotator id (-1 unknown); the Bradley-Terry model ignores it:
        P(y = 1) = sigmoid(rho(sigma_1) - rho(sigma_0)) (Eq. 2).
        """
        return pair_logits(output.score)

    def preference_loss(self, output: RewardOutput, labels: torch.Tensor, annotators: torch.Tensor | None = None
                        ) -> torch.Tensor:
        """() the loss of one batch with `labels` (B,) in [0, 1]: the soft-target cross-entropy of `pair_logits`
        (each label with its annotator) plus the output's auxiliary term."""
        return preference_loss(output, labels, self.pair_logits(output, annotators))

    @property
    def shuffles(self) -> int:
        """Independent shuffles of the training pairs the trainer draws per epoch. With S > 1 a step gathers S
        mini-batches, one per shuffle, and scores them with `forward_blocks`; the default 1 is one mini-batch."""
        return 1

    def forward_blocks(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                       mask: torch.Tensor) -> RewardOutput:
        """Score the S = `shuffles` mini-batches of a step in one pass (segments as the trainer gathers them: the
        first segments of blocks 0..S-1, then their second segments); with S = 1 it is the forward."""
        return self(observations, actions, timesteps, mask)

    def optimizer_groups(self) -> list[dict[str, Any]]:
        """AdamW parameter groups; a group's `lr_scale` multiplies the scheduled learning rate (default 1)."""
        return [{"params": list(self.parameters())}]

    def gradient_groups(self) -> dict[str, list[nn.Parameter]]:
        """Named groups partitioning the parameters, whose gradient norms training records (`grad/<name>`);
        {} (the default) records none."""
        return {}

    def fit_annotators(self, annotators: np.ndarray) -> None:
        """Index the training labels' annotator ids (M,) (-1 unknown); a model that ignores annotators does nothing."""
        return None

    def memberships(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(annotator ids (A,), memberships q_a (A, K), population mixture pi (K,)) of an annotator-aware model;
        None for a model that ignores annotators."""
        return None

    def rationalities(self) -> np.ndarray | None:
        """(A,) each annotator's learned rationality beta_a (the order of `memberships`' ids); None for a model
        that learns none."""
        return None

    def reward_choices(self) -> tuple[str, ...]:
        """Names of the rewards this model can relabel with, its default first; () when it holds one reward."""
        return ()

    @classmethod
    def reward_name_problem(cls, name: str, experts: int | None = None) -> str | None:
        """Why `name` cannot be one of this model's `reward_choices()` (with `experts` experts, where known), or
        None when it can: a run's `relabel_reward` is checked before its reward model trains."""
        return "it holds a single reward"

    def reward_weights(self) -> torch.Tensor | None:
        """(K,) the chosen reward's weights over the model's experts, for a model whose relabeling rewards mix its
        experts (relabeling records them); None otherwise."""
        return None

    def choose_reward(self, name: str) -> None:
        """Make `rewards`, `score` and relabeling read reward `name` (one of `reward_choices()`)."""
        choices = self.reward_choices()
        if name not in choices:
            have = f"choose from {', '.join(choices)}" if choices else "it holds a single reward"
            raise PrefMoEError(f"{type(self).__name__}: no reward {name!r} to relabel with ({have})")
        self.reward_choice = name

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


ModelClass = TypeVar("ModelClass", bound=type[RewardModel])
MODELS: dict[str, type[RewardModel]] = {}


def register_model(name: str) -> Callable[[ModelClass], ModelClass]:
    """Register a RewardModel subclass, built as cls(config, obs_dim, act_dim), under `name`; its class
    attributes (`markovian`, `uses_annotators`, `model_defaults`, `train_defaults`, `label_filter`) are read
    without building it."""

    def deco(cls: ModelClass) -> ModelClass:
        MODELS[name] = cls
        return cls

    return deco
