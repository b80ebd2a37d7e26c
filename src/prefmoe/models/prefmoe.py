"""PrefMoE: the PrefMMT backbone with K expert inter-modal encoders mixed by a trajectory-level router.

Relabeling note: the router runs once per window over its real steps, so the per-step reward at a window's last
position depends on the whole window through g(sigma); given fixed gates, r_t depends on steps <= t only.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models import expert_rewards
from prefmoe.models.attention import attention_mask
from prefmoe.models.backbone import IntraModalBackbone
from prefmoe.models.base import RewardModel, RewardOutput, mixture_pair_logits, register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.intermodal import InterModalEncoder
from prefmoe.models.router import BALANCE_LOSSES, Router, gate_entropy

ROUTED = "routed"
"""The reward sum_k g_k(sigma) r^k_t with each segment's own gates (Eq. 10), as a reward name."""
LOAD_MOMENTUM = 0.1
"""`gate_load` <- (1 - m) gate_load + m (the training batch's mean gate), as BatchNorm's running statistics."""


@register_model("prefmoe")
class PrefMoE(RewardModel):
    """r_t = sum_k g_k r^k_t (Eq. 10), rho = sum_k g_k rho^k (Eq. 11), aux_loss = lambda L_bal (Eqs. 12-13).

    The router variants of ModelConfig (router_input, router_temperature, router_lr_scale, gate_noise,
    balance_form, gate_entropy_coef, gate_mixes) are off at their defaults, which are the paper's router.
    """

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        c = config
        self.backbone = IntraModalBackbone(config, obs_dim, act_dim)
        stats = c.router_input == "stats"
        self.router: torch.nn.Module = Router(2 * (obs_dim + act_dim) if stats else c.width, c.router_dim,
                                              c.experts, c.router_temperature, c.gate_noise,
                                              summary="stats" if stats else "mean")
        self.experts = InterModalEncoder(config, experts=config.experts)
        if c.gate_mixes == "likelihoods":  # only then, so the paper router's checkpoints load as they were saved
            self.register_buffer("gate_load", torch.full((c.experts,), 1.0 / c.experts))  # (K,) pi
        self.reward_choice = self.default_reward

    def route(self, observations: torch.Tensor, actions: torch.Tensor, xs: torch.Tensor, xa: torch.Tensor,
              mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(g (B, K), c (B, d_r)) of the router on the streams `router_input` names; observations normalized."""
        if self.config.router_input == "embed":
            xs, xa = self.backbone.embed.state(observations), self.backbone.embed.action(actions)  # no E_t
        elif self.config.router_input == "stats":
            xs, xa = observations, actions
        c = self.router.context(xs, xa, mask)  # (B, d_r)  Eq. 5
        return self.router.gates(c), c  # (B, K)  Eq. 6

    def aux_loss(self, g: torch.Tensor) -> torch.Tensor:
        """() lambda L_bal (Eqs. 12-13, in the configured form) plus the per-segment gate-entropy term."""
        aux = self.config.balance_coef * BALANCE_LOSSES[self.config.balance_form](g)
        if self.config.gate_entropy_coef > 0:
            aux = aux + self.config.gate_entropy_coef * gate_entropy(g)
        return aux

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor, gates: torch.Tensor | None = None) -> RewardOutput:
        """`gates` (B, K), when given, replaces the router's output (to probe experts or causality), and the rewards
        and scores are the sums they weight, whichever reward the model has chosen."""
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        obs = self.normalizer(observations)
        xs, xa = self.backbone(obs, actions, timesteps, attn_mask)  # (B, T, d) each
        routed, c = self.route(obs, actions, xs, xa, mask)  # (B, K), (B, d_r)  Eqs. 5-6
        g = routed if gates is None else gates
        if self.training and gates is None and self.config.gate_mixes == "likelihoods":
            with torch.no_grad():
                self.gate_load.lerp_(g.mean(dim=0).to(self.gate_load), LOAD_MOMENTUM)
        # the experts read the shared streams as (1, B, T, d): their first LayerNorms broadcast them to K
        r_k = self.experts(xs.unsqueeze(0), xa.unsqueeze(0), attn_mask) * mask  # (K, B, T)  Eqs. 7-8
        rho_k = r_k.sum(dim=-1)  # (K, B)  Eq. 9
        read = self.reward_gates(g) if gates is None else gates  # given gates: the reward they weight
        rewards = torch.einsum("bk,kbt->bt", read, r_k)  # (B, T)  Eq. 10
        score = torch.einsum("bk,kb->b", read, rho_k)  # (B,)  Eq. 11
        return RewardOutput(rewards=rewards, score=score, aux_loss=self.aux_loss(g), gates=g, expert_scores=rho_k,
                            context=c)

    def pair_logits(self, output: RewardOutput, annotators: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) log-odds of the second segment: the score gap (`gate_mixes = scores`, Eq. 2 on Eq. 11), or with
        `likelihoods` the mixture sum_k g_k(pair) sigmoid(rho_k(sigma_1) - rho_k(sigma_0)), g(pair) the mean of the
        two segments' gates. Annotators are ignored either way."""
        if self.config.gate_mixes == "scores":
            return super().pair_logits(output, annotators)
        if output.gates is None or output.expert_scores is None:
            raise TypeError("PrefMoE.pair_logits needs the gates and expert scores of its forward")
        g, rho = output.gates.float(), output.expert_scores.float()  # (2B, K), (K, 2B)
        b = g.shape[0] // 2
        pair_gates = 0.5 * (g[:b] + g[b:])  # (B, K)
        return mixture_pair_logits(pair_gates.clamp_min(1e-30).log(), (rho[:, b:] - rho[:, :b]).T)

    def last_step_rewards(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
        """(B,) r at the last position, equal to forward's: the router runs once over the window, and the experts'
        final layer computes only the last query."""
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        obs = self.normalizer(observations)
        xs, xa = self.backbone(obs, actions, timesteps, attn_mask)  # (B, T, d) each
        g, _ = self.route(obs, actions, xs, xa, mask)  # (B, K)
        r_k = self.experts(xs.unsqueeze(0), xa.unsqueeze(0), attn_mask, last_only=True)[..., -1]  # (K, B)
        return torch.einsum("bk,kb->b", self.reward_gates(g), r_k) * mask[:, -1]  # (B,)

    # ----------------------------------------------------------------- rewards (gate_mixes = likelihoods)
    def reward_choices(self) -> tuple[str, ...]:
        """A variant with a `default_reward` (prefmoe-router-likelihood): `population` (sum_k pi_k r^k, pi =
        `gate_load`), `routed` (sum_k g_k(sigma) r^k, each segment's own gates, as `prefmoe` reads), `majority`
        and `expert-k` (prefmoe.models.expert_rewards); otherwise none: the routed reward is the only one."""
        return () if self.default_reward is None else expert_rewards.reward_names(self.config.experts, (ROUTED,))

    @classmethod
    def reward_name_problem(cls, name: str, experts: int | None = None) -> str | None:
        if cls.default_reward is None:
            return super().reward_name_problem(name, experts)
        return expert_rewards.reward_name_problem(name, experts, (ROUTED,))

    def reward_gates(self, g: torch.Tensor) -> torch.Tensor:
        """(B, K) the weights the chosen reward reads the experts with: the router's gates g (B, K) for the routed
        reward (the paper's, Eq. 10), else one weighting of the experts for every segment."""
        w = self.reward_weights()
        return g if w is None else w.to(g.dtype).expand(g.shape[0], -1)

    def reward_weights(self) -> torch.Tensor | None:
        """(K,) the chosen reward's weights over the experts, the same for every segment; None for the routed
        reward (each segment's own gates)."""
        if self.reward_choice is None or self.reward_choice == ROUTED:
            return None
        return expert_rewards.reward_weights(self.reward_choice, self.gate_load / self.gate_load.sum())

    def optimizer_groups(self) -> list[dict[str, Any]]:
        """One group, or with router_lr_scale != 1 the router's parameters in a group of their own."""
        if self.config.router_lr_scale == 1.0:
            return super().optimizer_groups()
        router = {id(p) for p in self.router.parameters()}
        return [{"params": [p for p in self.parameters() if id(p) not in router]},
                {"params": list(self.router.parameters()), "lr_scale": self.config.router_lr_scale}]

    def gradient_groups(self) -> dict[str, list[torch.nn.Parameter]]:
        """router, experts and backbone (the rest): together every parameter."""
        taken = {id(p) for m in (self.router, self.experts) for p in m.parameters()}
        return {"router": list(self.router.parameters()), "experts": list(self.experts.parameters()),
                "backbone": [p for p in self.parameters() if id(p) not in taken]}


def load_prefmmt_state(moe: RewardModel, state: Mapping[str, torch.Tensor], keep: tuple[str, ...] = ("router.",)
                       ) -> None:
    """Copy a PrefMMT state dict into `moe` (PrefMoE, or another model with its `backbone` and `experts`):
    backbone and normalizer as they are, the inter-modal encoder into every expert (experts' parameters are the
    single encoder's with a leading K dim). Entries whose names start with one of `keep` (the router) keep theirs.

    With K = 1 the result computes exactly what the PrefMMT computes (the router's softmax over one expert is 1).
    """
    own = moe.state_dict()
    new: dict[str, torch.Tensor] = {}
    for name, value in state.items():
        target = "experts." + name[len("inter."):] if name.startswith("inter.") else name
        if target not in own:
            raise PrefMoEError(f"load_prefmmt_state: PrefMMT parameter {name!r} has no counterpart in PrefMoE")
        expert = target.startswith("experts.")
        expected = own[target].shape[1:] if expert else own[target].shape
        if value.shape != expected:
            raise PrefMoEError(
                f"load_prefmmt_state: {name!r} has shape {tuple(value.shape)}, PrefMoE expects {tuple(expected)}"
            )
        new[target] = value.unsqueeze(0).expand_as(own[target]) if expert else value
    missing = sorted(n for n in own if n not in new and not n.startswith(keep))
    if missing:
        raise PrefMoEError(f"load_prefmmt_state: the PrefMMT state lacks {', '.join(missing[:5])}")
    moe.load_state_dict(new, strict=False)
