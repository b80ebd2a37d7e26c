"""prefmoe-annotator: K Bradley-Terry experts on PrefMoE's backbone, mixed per annotator in the likelihood.

PrefMoE mixes the experts' scores before the sigmoid, so it is one Bradley-Terry model of one content-dependent
reward. This model mixes their likelihoods with weights that belong to the annotator who gave the label:

    P(y = 1 | sigma_0, sigma_1, a) = sum_k q_a(k) sigmoid(rho_k(sigma_1) - rho_k(sigma_0)),   q_a = softmax(u_a),

with u_a a learned row of logits per annotator of the training labels (`annotator_ids`, kept in the state dict and
so in every checkpoint) and, for a label whose annotator is unknown or was not in training, the population
mixture pi = sum_a n_a q_a / sum_a n_a (n_a: the annotator's training labels). The expert rewards rho_k are
PrefMoE's (Eqs. 7-9), and with K = 1 the model is exactly PrefMMT.

Collapse: all experts start from one backbone and see the same pairs, so with equal memberships they all fit the
majority criterion. What separates them is the likelihood's gradient on the membership logits, which therefore
learn at `membership_lr_scale` (100) times the network's rate: at the network's rate a cpu-preset run (200-500
AdamW steps of about lr each) leaves them where they start, and the model stays the uniform mixture, no better
than a content-only one (docs/results/annotator-cpu). Random initial logits (`membership_init`) give each expert
a different share of each annotator's labels from the first step; an entropy penalty (`membership_entropy`, off
by default) pushes each annotator to one expert, but early, before the experts differ, it fixes a poor grouping.

EM (`membership_em_start`, the model's default 3): gradient steps leave the memberships soft and slow to follow
the experts, so from that epoch on every epoch starts with an E-step that sets q_a to the posterior of a's training
labels over the experts, with k-means' rule for an expert left empty (`em_step`, `training.membership_em`).

Rationality (`annotator_rationality`, the model's default on): labels of one criterion can be sharp or noisy, and
with only q_a an annotator's noise level can be fitted only by an expert of its own, whose scores are scaled down.
A learned beta_a per annotator, P = sum_k q_a(k) sigmoid(beta_a Delta_k), lets a noisy annotator join the expert
of its criterion. The label-weighted mean of log beta_a is held at 0, since a common scale of beta and rho is not
identified.
A known trap: with beta at `membership_lr_scale` (100) times the network's rate, a clean annotator's beta can fall
near 0 in the first epochs, before the experts differ, and stay there, its membership then drifting to the prior.
On the planted two-group pool (16 annotators, all beta = 4; tests/training/test_membership_em.py) that happened in
3 of seeds 0-5 (beta 0.03, 0.10, 0.08; the first two memberships drifted to max q 0.90 and 0.80, and the
second run lost the grouping, AMI 0.54). The same runs with beta learned at
a tenth of that rate (an experiment, no setting) kept every beta at 0.76 or more (the truth: 1) and the grouping in
6 of 6, but lost the grouping in 1 of 3 seeds of a pool with two noisy annotators (beta 0.7) that the default
grouped in 3 of 3; the default stays until a study settles it.

Why both are the defaults (`model_defaults`; `types` crowd, 10 annotators, cpu preset, docs/results/annotator-cpu):
with gradient memberships alone the energy annotator shared the posture expert in 3 of 3 seeds and a noisy type-5
annotator (ties 22%, 48% of its label probabilities within 0.2-0.8, against 4-14% for the others) held an expert
of its own; rationality alone left that grouping as it was (seed 2: the energy annotator got beta 0.28 on the
posture expert instead); EM alone separated energy but put the noisy annotator with the smoothness annotator
(seeds 0 and 2); both together recovered every group the labels can tell apart in 3 of 3 seeds.

Relabeling reads one reward (`choose_reward`): `population`, sum_k pi_k r^k_t (the default: the crowd's reward,
the one a label of an unknown annotator is predicted with), `majority`, r^k_t of the expert with the largest pi_k
(the criterion of the group most labels come from; unlike an index, it names the same group in every seed), or
`expert-k`, r^k_t (the reward of one group).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from prefmoe.errors import PrefMoEError
from prefmoe.models import expert_rewards
from prefmoe.models.attention import attention_mask
from prefmoe.models.backbone import IntraModalBackbone
from prefmoe.models.base import RewardModel, RewardOutput, mixture_pair_logits, register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.expert_rewards import POPULATION
from prefmoe.models.intermodal import InterModalEncoder


class AnnotatorOutput(RewardOutput):
    """The output of AnnotatorMixture: its `expert_scores` (K, B) are always set (its likelihood reads them)."""


@register_model("prefmoe-annotator")
class AnnotatorMixture(RewardModel):
    """A mixture of K Bradley-Terry experts whose weights are the labeling annotator's membership q_a."""

    uses_annotators = True
    model_defaults: ClassVar[dict[str, Any]] = {"membership_em_start": 3, "annotator_rationality": True}
    default_reward: ClassVar[str | None] = POPULATION

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        k, a = config.experts, config.annotators
        self.backbone = IntraModalBackbone(config, obs_dim, act_dim)
        self.experts = InterModalEncoder(config, experts=k)
        self.membership_logits = nn.Parameter(torch.randn(a, k) * config.membership_init)  # (A, K) u_a
        self.register_buffer("annotator_ids", torch.arange(a, dtype=torch.long))  # (A,) sorted, from the pool
        self.register_buffer("annotator_counts", torch.ones(a))  # (A,) training labels n_a
        if config.annotator_rationality:  # only then, so checkpoints without it load as they were saved
            self.rationality_logits = nn.Parameter(torch.zeros(a))  # (A,) s_a, log beta_a before centring
        self.reward_choice = self.default_reward

    # ----------------------------------------------------------------- annotators
    def fit_annotators(self, annotators: np.ndarray) -> None:
        ids, counts = np.unique(np.asarray(annotators, dtype=np.int64), return_counts=True)
        known = ids >= 0
        ids, counts = ids[known], counts[known]
        if ids.size != self.annotator_ids.numel():
            raise PrefMoEError(f"{type(self).__name__}: the labels have {ids.size} distinct annotators, the model "
                               f"was built for config.annotators = {self.annotator_ids.numel()}")
        self.annotator_ids.copy_(torch.as_tensor(ids))
        self.annotator_counts.copy_(torch.as_tensor(counts, dtype=torch.float32))

    def slots(self, annotators: torch.Tensor) -> torch.Tensor:
        """(B,) the membership row of each annotator id (B,); -1 (the population) for unknown or unseen ids."""
        ids = self.annotator_ids
        if ids.numel() == 0:
            return torch.full_like(annotators, -1)
        pos = torch.searchsorted(ids, annotators).clamp_max(ids.numel() - 1)
        return torch.where((ids[pos] == annotators) & (annotators >= 0), pos, -1)

    def log_population(self, log_q: torch.Tensor) -> torch.Tensor:
        """(K,) log pi, pi = the label-weighted mean membership; uniform when there are no annotators."""
        k = self.config.experts
        if log_q.shape[0] == 0:
            return log_q.new_full((k,), -float(np.log(k)))
        w = (self.annotator_counts / self.annotator_counts.sum()).log()  # (A,) log n_a / n
        return torch.logsumexp(w[:, None] + log_q, dim=0)  # (K,)

    @torch.no_grad()
    def em_step(self, log_lik: torch.Tensor) -> list[tuple[int, int]]:
        """Set the memberships to their EM posterior; returns the (annotator id, expert) moves of the empty-expert rule.

        `log_lik` (A, K) is the summed log-likelihood of each annotator's training labels under each expert alone
        (`expert_log_likelihoods`). The posterior is q_a(k) ~ pi_k exp(log_lik[a, k]) with pi the current
        population mixture. An expert that then holds no annotator (by argmax) takes the annotator whose labels its
        own expert explains worst per label, among the annotators of experts that hold two or more: k-means' rule
        for an empty cluster, without which an expert that loses its annotators early never gets a criterion.
        """
        log_q = self.membership_logits.float().log_softmax(dim=-1)
        log_lik = log_lik.to(log_q)
        post = (self.log_population(log_q)[None] + log_lik).log_softmax(dim=-1).clamp_min(-30.0)  # (A, K)
        choice = post.argmax(dim=-1)
        per_label = log_lik.gather(1, choice[:, None])[:, 0] / self.annotator_counts.clamp_min(1.0)
        moves = []
        for k in range(post.shape[1]):
            held = torch.bincount(choice, minlength=post.shape[1])
            if held[k] > 0:
                continue
            movable = held[choice] >= 2
            if not movable.any():
                break
            a = int(torch.where(movable, per_label, torch.inf).argmin())
            post[a] = torch.full_like(post[a], -30.0)
            post[a, k] = 0.0
            choice[a] = k
            moves.append((int(self.annotator_ids[a]), k))
        self.membership_logits.copy_(post.to(self.membership_logits.dtype))
        return moves

    def memberships(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with torch.no_grad():
            log_q = self.membership_logits.float().log_softmax(dim=-1)  # (A, K)
            pi = self.log_population(log_q).exp()
        return self.annotator_ids.cpu().numpy(), log_q.exp().cpu().numpy(), pi.cpu().numpy()

    def log_rationalities(self) -> torch.Tensor | None:
        """(A,) log beta_a, centred so that the label-weighted mean is 0; None without `annotator_rationality`."""
        if not self.config.annotator_rationality:
            return None
        s = self.rationality_logits.float()
        w = self.annotator_counts / self.annotator_counts.sum().clamp_min(1.0)
        return s - (w * s).sum()

    def rationalities(self) -> np.ndarray | None:
        """(A,) beta_a of each annotator of `annotator_ids`; None without `annotator_rationality`."""
        with torch.no_grad():
            log_beta = self.log_rationalities()
        return None if log_beta is None else log_beta.exp().cpu().numpy()

    def per_annotator_parameters(self) -> tuple[str, ...]:
        return ("membership_logits", "rationality_logits") if self.config.annotator_rationality \
            else ("membership_logits",)

    def optimizer_groups(self) -> list[dict[str, object]]:
        own = self.per_annotator_parameters()
        params = dict(self.named_parameters())
        return [{"params": [p for n, p in params.items() if n not in own]},
                {"params": [params[n] for n in own], "lr_scale": self.config.membership_lr_scale,
                 "weight_decay": 0.0}]

    # ----------------------------------------------------------------- rewards
    def reward_choices(self) -> tuple[str, ...]:
        return expert_rewards.reward_names(self.config.experts)

    @classmethod
    def reward_name_problem(cls, name: str, experts: int | None = None) -> str | None:
        return expert_rewards.reward_name_problem(name, experts)

    def reward_weights(self) -> torch.Tensor:
        """(K,) the weights of the chosen reward over the experts: pi, or one expert's indicator (the majority's:
        the largest pi_k, the lowest index on a tie)."""
        return expert_rewards.reward_weights(str(self.reward_choice),
                              self.log_population(self.membership_logits.log_softmax(dim=-1)).exp())

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor) -> AnnotatorOutput:
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        xs, xa = self.backbone(self.normalizer(observations), actions, timesteps, attn_mask)  # (B, T, d) each
        r_k = self.experts(xs.unsqueeze(0), xa.unsqueeze(0), attn_mask) * mask  # (K, B, T)  Eqs. 7-8
        rho_k = r_k.sum(dim=-1)  # (K, B)  Eq. 9
        w = self.reward_weights().to(r_k.dtype)  # (K,)
        rewards = torch.einsum("k,kbt->bt", w, r_k)  # (B, T) the chosen reward
        score = torch.einsum("k,kb->b", w, rho_k)  # (B,)
        return AnnotatorOutput(rewards=rewards, score=score, aux_loss=self.entropy_penalty(), expert_scores=rho_k)

    def last_step_rewards(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
        """(B,) the chosen reward at the last position, equal to forward's (the experts' final layer computes
        only the last query)."""
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        xs, xa = self.backbone(self.normalizer(observations), actions, timesteps, attn_mask)  # (B, T, d) each
        r_k = self.experts(xs.unsqueeze(0), xa.unsqueeze(0), attn_mask, last_only=True)[..., -1]  # (K, B)
        return torch.einsum("k,kb->b", self.reward_weights().to(r_k.dtype), r_k) * mask[:, -1]  # (B,)

    # ----------------------------------------------------------------- likelihood
    def entropy_penalty(self) -> torch.Tensor:
        """() membership_entropy * sum_a (n_a / n) H(q_a): zero when every annotator holds one expert."""
        log_q = self.membership_logits.log_softmax(dim=-1)  # (A, K)
        if self.config.membership_entropy == 0 or log_q.shape[0] == 0:
            return log_q.new_zeros(())
        h = -(log_q.exp() * log_q).sum(dim=-1)  # (A,)
        w = self.annotator_counts / self.annotator_counts.sum()
        return self.config.membership_entropy * (w * h).sum()

    def log_memberships(self, annotators: torch.Tensor | None, n: int) -> torch.Tensor:
        """(n, K) log q of each label's annotator; log pi for unknown or unseen annotators (or None)."""
        log_q = self.membership_logits.float().log_softmax(dim=-1)  # (A, K)
        table = torch.cat([log_q, self.log_population(log_q)[None]])  # (A + 1, K): row -1 is the population
        if annotators is None:
            return table[-1].expand(n, -1)
        return table[self.slots(annotators.to(self.annotator_ids.device))]  # (n, K)

    def expert_log_odds(self, output: RewardOutput, annotators: torch.Tensor | None = None) -> torch.Tensor:
        """(B, K) each expert's log-odds of the second segment for the label's annotator, beta_a Delta_k (beta = 1
        without `annotator_rationality`, and for an unknown or unseen annotator)."""
        if not isinstance(output, AnnotatorOutput) or output.expert_scores is None:
            raise TypeError("AnnotatorMixture needs the AnnotatorOutput of its forward")
        rho = output.expert_scores.float()  # (K, 2B)
        b = rho.shape[1] // 2
        delta = (rho[:, b:] - rho[:, :b]).T  # (B, K)
        log_beta = self.log_rationalities()
        if log_beta is None or annotators is None:  # no annotator: the population's beta = 1
            return delta
        table = torch.cat([log_beta, log_beta.new_zeros(1)])  # (A + 1,): row -1 is the population's beta = 1
        return delta * table[self.slots(annotators.to(self.annotator_ids.device))].exp()[:, None]

    def expert_log_likelihoods(self, output: RewardOutput, labels: torch.Tensor,
                               annotators: torch.Tensor | None = None) -> torch.Tensor:
        """(B, K) log P_k(y | pair, a) of each (soft) label under each expert alone."""
        z = self.expert_log_odds(output, annotators)
        y = labels.float().to(z.device)[:, None]
        return y * F.logsigmoid(z) + (1.0 - y) * F.logsigmoid(-z)

    def pair_logits(self, output: RewardOutput, annotators: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) log P / (1 - P) of the mixture P = sum_k q_a(k) sigmoid(beta_a Delta_k), in log-sum-exp form."""
        delta = self.expert_log_odds(output, annotators)  # (B, K)
        return mixture_pair_logits(self.log_memberships(annotators, delta.shape[0]), delta)  # (B, K) -> (B,)

