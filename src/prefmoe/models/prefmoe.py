"""PrefMoE: the PrefMMT backbone with K expert inter-modal encoders mixed by a trajectory-level router.

Relabeling note: the router runs once per window over its real steps, so the per-step reward at a window's last
position depends on the whole window through g(sigma); given fixed gates, r_t depends on steps <= t only.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models.attention import attention_mask
from prefmoe.models.backbone import IntraModalBackbone
from prefmoe.models.base import RewardModel, RewardOutput, register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.intermodal import InterModalEncoder
from prefmoe.models.router import Router, balance_loss


@register_model("prefmoe")
class PrefMoE(RewardModel):
    """r_t = sum_k g_k r^k_t (Eq. 10), rho = sum_k g_k rho^k (Eq. 11), aux_loss = lambda L_bal (Eqs. 12-13)."""

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        self.backbone = IntraModalBackbone(config, obs_dim, act_dim)
        self.router: torch.nn.Module = Router(config.width, config.router_dim, config.experts)
        self.experts = InterModalEncoder(config, experts=config.experts)

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor, gates: torch.Tensor | None = None) -> RewardOutput:
        """`gates` (B, K), when given, replaces the router's output (to probe experts or causality)."""
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        xs, xa = self.backbone(self.normalizer(observations), actions, timesteps, attn_mask)  # (B, T, d) each
        g = self.router(xs, xa, mask) if gates is None else gates  # (B, K)  Eqs. 5-6
        # the experts read the shared streams as (1, B, T, d): their first LayerNorms broadcast them to K
        r_k = self.experts(xs.unsqueeze(0), xa.unsqueeze(0), attn_mask) * mask  # (K, B, T)  Eqs. 7-8
        rho_k = r_k.sum(dim=-1)  # (K, B)  Eq. 9
        rewards = torch.einsum("bk,kbt->bt", g, r_k)  # (B, T)  Eq. 10
        score = torch.einsum("bk,kb->b", g, rho_k)  # (B,)  Eq. 11
        aux = self.config.balance_coef * balance_loss(g)  # ()  Eqs. 12-13
        return RewardOutput(rewards=rewards, score=score, aux_loss=aux, gates=g)

    def last_step_rewards(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
        """(B,) r at the last position, equal to forward's: the router runs once over the window, and the experts'
        final layer computes only the last query."""
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        xs, xa = self.backbone(self.normalizer(observations), actions, timesteps, attn_mask)  # (B, T, d) each
        g = self.router(xs, xa, mask)  # (B, K)
        r_k = self.experts(xs.unsqueeze(0), xa.unsqueeze(0), attn_mask, last_only=True)[..., -1]  # (K, B)
        return torch.einsum("bk,kb->b", g, r_k) * mask[:, -1]  # (B,)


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
