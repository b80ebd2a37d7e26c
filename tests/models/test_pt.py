import torch

from prefmoe.models.pt import PreferenceTransformer
from prefmoe.models.router import masked_mean
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments


def test_score_without_weighted_sum_is_the_mean_per_step_reward() -> None:
    torch.manual_seed(0)
    model = PreferenceTransformer(TINY.replace(weighted_sum=False), OBS_DIM, ACT_DIM)
    obs, act, ts, mask = segments(pad_left=3)
    out = model(obs, act, ts, mask)
    assert torch.allclose(out.score, masked_mean(out.rewards, mask), atol=1e-6)


def test_weighted_sum_score_lies_within_the_range_of_the_step_outputs() -> None:
    # z_t is a convex combination of the r_i, so its mean lies between min r and max r (and differs from mean r)
    torch.manual_seed(0)
    model = PreferenceTransformer(TINY, OBS_DIM, ACT_DIM)
    obs, act, ts, mask = segments(pad_left=3)
    out = model(obs, act, ts, mask)
    real = out.rewards[:, 3:]
    assert torch.all(out.score >= real.min(1).values - 1e-6) and torch.all(out.score <= real.max(1).values + 1e-6)
    assert not torch.allclose(out.score, real.mean(1))


def test_step_reward_reads_the_action_of_the_same_step() -> None:
    torch.manual_seed(0)
    model = PreferenceTransformer(TINY, OBS_DIM, ACT_DIM)
    obs, act, ts, mask = segments(batch=2, length=6)
    act2 = act.clone()
    act2[:, 3] += 1.0
    a, b = model(obs, act, ts, mask).rewards, model(obs, act2, ts, mask).rewards
    assert torch.allclose(a[:, :3], b[:, :3], atol=1e-6) and not torch.allclose(a[:, 3], b[:, 3])
