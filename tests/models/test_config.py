import dataclasses

import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.models.config import MODEL_PRESETS, ModelConfig, model_preset


def test_presets_hold_the_issue_table() -> None:
    got = {name: (c.width, c.heads, c.intra_layers, c.inter_layers, c.pt_layers, c.max_timestep)
           for name, c in MODEL_PRESETS.items()}
    assert got == {"smoke": (32, 2, 1, 1, 1, 20), "cpu": (64, 4, 1, 1, 1, 50), "paper": (256, 4, 3, 3, 1, 200)}
    assert all(c.router_dim == 128 and c.balance_coef == 1e-2 and c.experts == 4 for c in MODEL_PRESETS.values())


def test_config_round_trips_through_a_dict() -> None:
    c = ModelConfig(width=48, heads=3, experts=2, weighted_sum=False)
    assert ModelConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize("field,value", [("heads", 5), ("activation", "swish"), ("experts", 0), ("dropout", 1.0)])
def test_invalid_field_raises_naming_it(field: str, value: object) -> None:
    with pytest.raises(PrefMoEError, match=field):
        dataclasses.replace(ModelConfig(), **{field: value})


def test_unknown_field_and_preset_raise() -> None:
    with pytest.raises(PrefMoEError, match="bogus"):
        ModelConfig.from_dict({"bogus": 1})
    with pytest.raises(PrefMoEError, match="huge"):
        model_preset("huge")


def test_replace_ignores_none_overrides() -> None:
    c = model_preset("cpu").replace(experts=2, width=None)
    assert (c.experts, c.width) == (2, 64)


def test_fields_added_later_stay_out_of_the_dict_at_their_defaults() -> None:
    keys = set(ModelConfig().to_dict())
    assert keys.isdisjoint(ModelConfig.later_fields)
    assert ModelConfig(annotators=10).to_dict()["annotators"] == 10
    assert ModelConfig.from_dict(ModelConfig(membership_entropy=0.1).to_dict()).membership_entropy == 0.1
