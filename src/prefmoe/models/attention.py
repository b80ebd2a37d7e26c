"""GPT-2-style pre-LN attention blocks: causal self-attention and causal cross-attention between two streams.

Masks are boolean (B, 1, T, T), True where query i may attend key j: key j is a real step, j <= i when causal, and
i always attends itself, so that a padded query (whose keys may all be padding) stays finite; its output is
garbage that the models zero out, and no real step ever attends a padded one.

Speed (torch 2.13, CPU): scaled_dot_product_attention runs its fused flash kernel only when the attention dropout
is 0; attention dropout > 0 falls back to the math path (two bmm, a materialized (N, h, Tq, Tk) softmax and a
Bernoulli mask of that size), 2-3x slower. Attention dropout is therefore its own setting (`attn_dropout`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from prefmoe.models.layers import layer_norm, linear

_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "gelu": nn.GELU, "leaky_relu": nn.LeakyReLU}


def activation_layer(name: str) -> nn.Module:
    return _ACTIVATIONS[name]()


def attention_mask(mask: torch.Tensor, causal: bool) -> torch.Tensor:
    """(B, T) bool real-step mask -> (B, 1, T, T) bool attention mask."""
    t = mask.shape[1]
    eye = torch.eye(t, dtype=torch.bool, device=mask.device)
    allowed = mask[:, None, None, :]  # (B, 1, 1, T): the key is a real step
    if causal:
        allowed = allowed & torch.ones(t, t, dtype=torch.bool, device=mask.device).tril()
    return allowed | eye


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, heads: int, mask: torch.Tensor,
           dropout: float = 0.0) -> torch.Tensor:
    """Multi-head softmax(q k^T / sqrt(d_h) + M) v.

    q (*, Tq, d), k (*, Tk, d), v (*, Tk, d_v) with any leading dims (B, or K experts by B); mask broadcastable
    to (*, 1, Tq, Tk). Leading dims are flattened into one batch dim so the fused kernels apply.
    """
    lead, tq, tk = q.shape[:-2], q.shape[-2], k.shape[-2]
    mask = mask.expand(*lead, 1, tq, tk).reshape(-1, 1, tq, tk)

    def split(x: torch.Tensor) -> torch.Tensor:  # (*, T, d) -> (N, h, T, d / h)
        return x.reshape(-1, x.shape[-2], heads, x.shape[-1] // heads).transpose(1, 2)

    if q.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
        # torch 2.13's CPU flash-attention backward is ~9x slower in bf16 than in fp32 (docs/performance.md):
        # under autocast the attention itself stays fp32; the projections around it still run in bf16.
        with torch.autocast("cpu", enabled=False):
            y = F.scaled_dot_product_attention(split(q).float(), split(k).float(), split(v).float(), attn_mask=mask,
                                               dropout_p=dropout)
    else:
        y = F.scaled_dot_product_attention(split(q), split(k), split(v), attn_mask=mask, dropout_p=dropout)
    y = y.transpose(1, 2)  # (N, Tq, h, d_v / h)
    return y.reshape(*lead, tq, -1)  # (*, Tq, d_v)


class FeedForward(nn.Module):
    def __init__(self, width: int, hidden: int, activation: str, dropout: float, experts: int | None = None) -> None:
        super().__init__()
        self.fc = linear(width, hidden, experts)
        self.act = activation_layer(activation)
        self.proj = linear(hidden, width, experts)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.proj(self.act(self.fc(x))))


class AttentionOutput(nn.Module):
    """Heads -> softmax attention (dropout `attn_dropout`) -> output projection -> residual dropout `dropout`.

    Shared by both block kinds; `attn_dropout` None means the residual `dropout`.
    """

    def __init__(self, width: int, heads: int, dropout: float, experts: int | None = None,
                 attn_dropout: float | None = None) -> None:
        super().__init__()
        self.heads = heads
        self.attn_dropout = dropout if attn_dropout is None else attn_dropout
        self.proj = linear(width, width, experts)
        self.drop = nn.Dropout(dropout)

    def forward(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        y = attend(q, k, v, self.heads, mask, self.attn_dropout if self.training else 0.0)
        return self.drop(self.proj(y))


class SelfAttentionBlock(nn.Module):
    """x <- x + Attn(LN(x)); x <- x + FFN(LN(x)), with a causal mask (GPT-2 / nanoGPT Block)."""

    def __init__(self, width: int, heads: int, hidden: int, activation: str, dropout: float,
                 attn_dropout: float | None = None) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.attn = AttentionOutput(width, heads, dropout, attn_dropout=attn_dropout)
        self.ln_2 = nn.LayerNorm(width)
        self.mlp = FeedForward(width, hidden, activation, dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        # x (B, T, d), mask (B, 1, T, T) -> (B, T, d), or (B, 1, d) at the last position only when last_only
        q, k, v = self.qkv(self.ln_1(x)).chunk(3, dim=-1)  # (B, T, d) each
        if last_only:  # exact: the last query reads every key, and the rest of the block is per position
            x, q, mask = x[..., -1:, :], q[..., -1:, :], mask[..., -1:, :]
        x = x + self.attn(q, k, v, mask)
        return x + self.mlp(self.ln_2(x))


class CrossAttentionBlock(nn.Module):
    """x <- x + Attn(Q = LN(x), K/V = LN(y)); x <- x + FFN(LN(x)): stream x reads stream y.

    With experts=K every parameter gets a leading K dim and x, y are (K, B, T, d), or (1, B, T, d) when shared by
    all experts: K blocks in one batched op.
    """

    def __init__(self, width: int, heads: int, hidden: int, activation: str, dropout: float,
                 experts: int | None = None, attn_dropout: float | None = None) -> None:
        super().__init__()
        self.ln_q = layer_norm(width, experts)
        self.ln_kv = layer_norm(width, experts)
        self.q = linear(width, width, experts)
        self.kv = linear(width, 2 * width, experts)
        self.attn = AttentionOutput(width, heads, dropout, experts, attn_dropout)
        self.ln_2 = layer_norm(width, experts)
        self.mlp = FeedForward(width, hidden, activation, dropout, experts)

    def forward(self, x: torch.Tensor, y: torch.Tensor, mask: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        # x, y (*, B, T, d) with * = () or (K,); mask (B, 1, T, T); last_only: output (*, B, 1, d) at the last step
        if last_only:  # exact: only the last query is needed, keys/values still come from every step of y
            x, mask = x[..., -1:, :], mask[..., -1:, :]
        q = self.q(self.ln_q(x))  # (*, B, T, d)
        k, v = self.kv(self.ln_kv(y)).chunk(2, dim=-1)  # (*, B, T, d) each
        x = x + self.attn(q, k, v, mask)
        return x + self.mlp(self.ln_2(x))
