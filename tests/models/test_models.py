"""Behaviour every registered reward model shares: shapes, padding, causality of `rewards`, determinism."""

import pytest
import torch
from safetensors.torch import load_file, save_file

from prefmoe.errors import PrefMoEError
from prefmoe.models.registry import build_model
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments

NAMES = ["mr", "pt", "prefmmt", "prefmoe", "prefmoe-uniform", "prefmmt-wide"]


def make(name: str, seed: int = 0):
    torch.manual_seed(seed)
    return build_model(name, TINY, OBS_DIM, ACT_DIM).eval()


@pytest.mark.parametrize("name", NAMES)
def test_output_shapes_and_finite_differentiable_score(name: str) -> None:
    model = make(name)
    model.train()
    out = model(*segments(batch=4, length=8, pad_left=3))
    assert out.rewards.shape == (4, 8) and out.score.shape == (4,) and out.aux_loss.shape == ()
    assert (out.gates is not None) == name.startswith("prefmoe")
    assert torch.isfinite(out.rewards).all() and torch.isfinite(out.score).all()
    (out.score.sum() + out.aux_loss).backward()
    assert all(p.grad is not None for n, p in model.named_parameters() if not n.startswith("router."))


@pytest.mark.parametrize("name", NAMES)
def test_rewards_are_zero_at_padding_and_padded_inputs_do_not_matter(name: str) -> None:
    model = make(name)
    obs, act, ts, mask = segments(batch=3, length=8, pad_left=3)
    out = model(obs, act, ts, mask)
    assert torch.all(out.rewards[:, :3] == 0)
    obs2, act2 = obs.clone(), act.clone()
    obs2[:, :3] = 50.0
    act2[:, :3] = -7.0
    out2 = model(obs2, act2, ts, mask)
    assert torch.allclose(out.rewards, out2.rewards, atol=1e-5)
    assert torch.allclose(out.score, out2.score, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_left_padded_window_matches_the_unpadded_segment(name: str) -> None:
    model = make(name)
    obs, act, ts, mask = segments(batch=3, length=8, pad_left=3)
    padded = model(obs, act, ts, mask)
    short = model(obs[:, 3:], act[:, 3:], ts[:, 3:], mask[:, 3:])
    assert torch.allclose(padded.rewards[:, 3:], short.rewards, atol=1e-5)
    assert torch.allclose(padded.score, short.score, atol=1e-5)
    assert torch.allclose(model.last_step_rewards(obs, act, ts, mask), short.rewards[:, -1], atol=1e-5)


@pytest.mark.parametrize("name", ["mr", "pt", "prefmmt", "prefmmt-wide", "prefmoe-uniform"])
def test_reward_at_t_ignores_later_steps(name: str) -> None:
    model = make(name)
    obs, act, ts, mask = segments(batch=2, length=8)
    obs2, act2 = obs.clone(), act.clone()
    obs2[:, 5:] += 3.0
    act2[:, 5:] *= -1.0
    a, b = model(obs, act, ts, mask).rewards, model(obs2, act2, ts, mask).rewards
    assert torch.allclose(a[:, :5], b[:, :5], atol=1e-6)
    assert not torch.allclose(a[:, 5:], b[:, 5:])


def test_prefmoe_reward_at_t_ignores_later_steps_given_fixed_gates() -> None:
    model = make("prefmoe")
    obs, act, ts, mask = segments(batch=2, length=8)
    gates = torch.tensor([[0.2, 0.5, 0.3], [0.6, 0.1, 0.3]])
    obs2 = obs.clone()
    obs2[:, 5:] += 3.0
    a = model(obs, act, ts, mask, gates=gates).rewards
    b = model(obs2, act, ts, mask, gates=gates).rewards
    assert torch.allclose(a[:, :5], b[:, :5], atol=1e-6)
    # the router sees the whole window, so without fixed gates the early rewards do move
    assert not torch.allclose(model(obs, act, ts, mask).rewards[:, :5], model(obs2, act, ts, mask).rewards[:, :5])


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_builds_the_same_model(name: str) -> None:
    batch = segments(seed=3)
    assert torch.equal(make(name, seed=5)(*batch).score, make(name, seed=5)(*batch).score)
    assert not torch.equal(make(name, seed=5)(*batch).score, make(name, seed=6)(*batch).score)


@pytest.mark.parametrize("name", ["mr", "prefmmt", "prefmoe"])
def test_sum_models_score_the_sum_of_their_rewards(name: str) -> None:
    out = make(name)(*segments(pad_left=2))
    assert torch.allclose(out.score, out.rewards.sum(dim=1), atol=1e-5)


def test_wrong_observation_width_raises_a_user_error() -> None:
    obs, act, ts, mask = segments()
    with pytest.raises(PrefMoEError, match=r"observations must be \(B, T, 5\)"):
        make("prefmmt")(obs[..., :4], act, ts, mask)


def test_segments_longer_than_the_timestep_embedding_raise_a_user_error() -> None:
    obs, act, ts, mask = segments(length=TINY.max_timestep + 1)
    with pytest.raises(PrefMoEError, match="max_timestep"):
        make("prefmoe")(obs, act, ts, mask)
    assert make("mr")(obs, act, ts, mask).rewards.shape == mask.shape  # MR has no timestep embedding


@pytest.mark.parametrize("name", NAMES)
def test_state_dict_round_trips_through_safetensors_into_a_fresh_build(name: str, tmp_path) -> None:
    model = make(name, seed=1)
    save_file(model.state_dict(), str(tmp_path / "m.safetensors"))
    fresh = make(name, seed=2)
    fresh.load_state_dict(load_file(str(tmp_path / "m.safetensors")))
    batch = segments(pad_left=1)
    assert torch.equal(fresh(*batch).score, model(*batch).score)


@pytest.mark.parametrize("name", ["pt", "prefmoe"])
def test_dropout_in_training_mode_is_reproducible_under_a_seed(name: str) -> None:
    torch.manual_seed(0)
    model = build_model(name, TINY.replace(dropout=0.3), OBS_DIM, ACT_DIM).train()
    batch = segments()
    torch.manual_seed(7)
    a = model(*batch).score
    torch.manual_seed(7)
    b = model(*batch).score
    c = model(*batch).score
    assert torch.equal(a, b) and not torch.equal(a, c)
