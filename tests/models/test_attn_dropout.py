"""Attention-weight dropout is its own setting: None follows `dropout` (old configs mean what they meant)."""

from __future__ import annotations

import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models.attention import AttentionOutput
from prefmoe.models.config import ModelConfig, model_preset
from prefmoe.models.prefmoe import PrefMoE
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments


def _attention_dropouts(model: torch.nn.Module) -> set[float]:
    return {m.attn_dropout for m in model.modules() if isinstance(m, AttentionOutput)}


def test_unset_attention_dropout_follows_the_residual_dropout() -> None:
    assert _attention_dropouts(PrefMoE(TINY.replace(dropout=0.2), OBS_DIM, ACT_DIM)) == {0.2}
    assert _attention_dropouts(PrefMoE(TINY.replace(dropout=0.2, attn_dropout=0.0), OBS_DIM, ACT_DIM)) == {0.0}


def test_cpu_preset_turns_off_only_attention_dropout_and_paper_keeps_both() -> None:
    cpu, paper = model_preset("cpu"), model_preset("paper")
    assert (cpu.dropout, cpu.attn_dropout) == (0.1, 0.0)
    assert (paper.dropout, paper.attn_dropout) == (0.1, None)


def test_attention_dropout_acts_in_training_only() -> None:
    torch.manual_seed(0)
    model = PrefMoE(TINY.replace(attn_dropout=0.5), OBS_DIM, ACT_DIM)
    batch = segments()
    train = [model(*batch).score for _ in range(2)]
    model.eval()
    evals = [model(*batch).score for _ in range(2)]
    assert not torch.allclose(train[0], train[1]) and torch.equal(evals[0], evals[1])


def test_attention_dropout_out_of_range_is_rejected() -> None:
    with pytest.raises(PrefMoEError, match="attn_dropout"):
        ModelConfig(attn_dropout=1.0)
