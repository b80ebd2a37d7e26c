import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from prefmoe.errors import PrefMoEError
from prefmoe.models.normalizer import ObservationNormalizer
from prefmoe.models.registry import build_model
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY


def test_fitted_normalizer_standardizes_and_maps_constant_dims_to_zero() -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(3.0, 5.0, size=(1000, 3)).astype(np.float32)
    obs[:, 2] = 7.0
    norm = ObservationNormalizer(3)
    norm.fit(obs)
    out = norm(torch.from_numpy(obs))
    assert torch.allclose(out[:, :2].mean(0), torch.zeros(2), atol=1e-4)
    assert torch.allclose(out[:, :2].std(0, unbiased=False), torch.ones(2), atol=1e-4)
    assert torch.all(out[:, 2] == 0)


def test_fit_rejects_wrong_width_and_nan() -> None:
    norm = ObservationNormalizer(3)
    with pytest.raises(PrefMoEError, match=r"\(N, 3\)"):
        norm.fit(np.zeros((4, 2)))
    with pytest.raises(PrefMoEError, match="NaN"):
        norm.fit(np.full((4, 3), np.nan))


def test_normalizer_statistics_travel_in_the_safetensors_state_dict(tmp_path) -> None:
    model = build_model("mr", TINY, OBS_DIM, ACT_DIM)
    model.fit_normalizer(np.random.default_rng(1).normal(2.0, 3.0, size=(500, OBS_DIM)))
    save_file(model.state_dict(), str(tmp_path / "m.safetensors"))
    fresh = build_model("mr", TINY, OBS_DIM, ACT_DIM)
    fresh.load_state_dict(load_file(str(tmp_path / "m.safetensors")))
    assert torch.equal(fresh.normalizer.mean, model.normalizer.mean)
    assert torch.equal(fresh.normalizer.std, model.normalizer.std)
    assert not torch.allclose(fresh.normalizer.mean, torch.zeros(OBS_DIM))


def test_chunked_fit_matches_a_single_pass() -> None:
    obs = np.random.default_rng(2).normal(1e3, 2.0, size=(1001, 4)).astype(np.float32)
    a, b = ObservationNormalizer(4), ObservationNormalizer(4)
    a.fit(obs, chunk=64)
    b.fit(torch.from_numpy(obs), chunk=10_000)
    assert torch.allclose(a.mean, b.mean) and torch.allclose(a.std, b.std)
    assert torch.allclose(a.std, torch.from_numpy(obs.astype(np.float64).std(0)).float(), rtol=1e-5)
