import pytest
import torch

from prefmoe.models.config import MODEL_PRESETS
from prefmoe.models.controls import UniformPrefMoE, matched_inter_hidden
from prefmoe.models.registry import build_model
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments


@pytest.mark.parametrize("preset", sorted(MODEL_PRESETS))
def test_wide_prefmmt_matches_prefmoe_parameter_count(preset: str) -> None:
    config = MODEL_PRESETS[preset]
    with torch.device("meta"):  # counts without allocating the paper-size weights
        moe = build_model("prefmoe", config, 17, 6).n_parameters()
        wide = build_model("prefmmt-wide", config, 17, 6).n_parameters()
        plain = build_model("prefmmt", config, 17, 6).n_parameters()
    assert abs(wide - moe) / moe < 0.05
    assert wide > 1.5 * plain


def test_wide_prefmmt_widens_the_inter_modal_feed_forward_only() -> None:
    wide = build_model("prefmmt-wide", TINY, OBS_DIM, ACT_DIM)
    hidden = matched_inter_hidden(TINY, OBS_DIM, ACT_DIM)
    assert hidden > TINY.inter_hidden
    assert wide.inter.layers[0].state_from_action.mlp.fc.out_features == hidden
    assert wide.backbone.state_encoder[0].mlp.fc.out_features == TINY.mlp_ratio * TINY.width
    assert wide.config == TINY


def test_uniform_prefmoe_has_equal_fixed_gates_no_router_and_no_balance_loss() -> None:
    model = UniformPrefMoE(TINY, OBS_DIM, ACT_DIM)
    out = model(*segments(batch=3))
    assert torch.all(out.gates == 1 / TINY.experts) and out.aux_loss.item() == 0.0
    assert not any(n.startswith("router.") for n, _ in model.named_parameters())
