import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.models.base import register_model
from prefmoe.models.mr import MR
from prefmoe.models.registry import MODELS, build_model, model_names
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY


def test_all_six_models_are_registered() -> None:
    assert {"mr", "pt", "prefmmt", "prefmoe", "prefmoe-uniform", "prefmmt-wide"} <= set(model_names())


def test_unknown_model_name_raises_listing_the_choices() -> None:
    with pytest.raises(PrefMoEError, match="unknown reward model 'gpt'.*prefmoe"):
        build_model("gpt", TINY, OBS_DIM, ACT_DIM)


def test_registered_factory_is_built_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(MODELS, "tmp-mr", MODELS["mr"])
    register_model("tmp-mr")(MR)
    model = build_model("tmp-mr", TINY, OBS_DIM, ACT_DIM)
    assert isinstance(model, MR) and model.markovian and (model.obs_dim, model.act_dim) == (OBS_DIM, ACT_DIM)


def test_a_model_derived_from_a_registered_one_names_it_as_its_base() -> None:
    from prefmoe.models.registry import base_model

    assert base_model("prefmoe-router-stats-sharp") == "prefmoe" and base_model("prefmoe-uniform") == "prefmoe"
    assert base_model("mr") is None and base_model("prefmoe") is None
    with pytest.raises(PrefMoEError, match="prefmoe"):
        base_model("prefmoe-router-nothing")
