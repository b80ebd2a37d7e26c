from __future__ import annotations

import torch
from torch import nn

from prefmoe.models.ensemble import ENSEMBLE_SIZE, MREnsemble
from prefmoe.models.mr import reward_mlp
from prefmoe.models.registry import build_model
from prefmoe.training.loss import bradley_terry_loss
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments


def _member_mlps(model: MREnsemble) -> list[nn.Sequential]:
    """Each member as MR's own nn.Sequential, with the ensemble's stacked weights copied in."""
    mlps = []
    layers = [*model.hidden, model.head]
    for m in range(model.members):
        mlp = reward_mlp(OBS_DIM + ACT_DIM, TINY.mr_hidden, TINY.mr_layers)
        linears = [mod for mod in mlp if isinstance(mod, nn.Linear)]
        with torch.no_grad():
            for lin, stacked in zip(linears, layers, strict=True):
                lin.weight.copy_(stacked.weight[m].T)
                lin.bias.copy_(stacked.bias[m, 0])
        mlps.append(mlp)
    return mlps


def _fitted(name: str = "rime", seed: int = 0) -> MREnsemble:
    torch.manual_seed(seed)
    model = build_model(name, TINY, OBS_DIM, ACT_DIM)
    obs, *_ = segments(batch=16, seed=9)
    model.fit_normalizer(obs.reshape(-1, OBS_DIM))
    return model


def test_the_batched_ensemble_equals_a_loop_over_member_mlps() -> None:
    model = _fitted()
    obs, act, ts, mask = segments(batch=6, pad_left=2)
    out = model(obs, act, ts, mask)
    x = torch.cat([model.normalizer(obs), act], dim=-1)
    for m, mlp in enumerate(_member_mlps(model)):
        expected = mlp(x).squeeze(-1) * mask
        torch.testing.assert_close(out.member_rewards[m], expected)
        torch.testing.assert_close(out.member_scores[m], expected.sum(dim=1))
    torch.testing.assert_close(out.rewards, out.member_rewards.mean(dim=0))
    torch.testing.assert_close(out.score, out.member_scores.mean(dim=0))


def test_the_ensemble_has_three_members_of_three_hidden_layers_by_default() -> None:
    model = build_model("mr-ensemble", TINY.replace(mr_layers=3), OBS_DIM, ACT_DIM)
    assert model.members == ENSEMBLE_SIZE == 3
    assert len(model.hidden) == 3
    assert model.hidden[0].weight.shape == (3, OBS_DIM + ACT_DIM, TINY.mr_hidden)


def test_members_start_from_different_weights() -> None:
    out = _fitted()(*segments(batch=4))
    assert not torch.allclose(out.member_scores[0], out.member_scores[1])


def test_padded_steps_get_zero_reward_in_every_member() -> None:
    out = _fitted()(*segments(batch=3, pad_left=3))
    assert torch.all(out.member_rewards[:, :, :3] == 0)
    assert torch.all(out.member_rewards[:, :, 3:] != 0)


def test_the_loss_is_the_sum_of_the_member_bradley_terry_losses() -> None:
    model = _fitted()
    out = model(*segments(batch=8))
    labels = torch.tensor([0.0, 1.0, 0.5, 1.0])
    expected = sum(bradley_terry_loss(out.member_scores[m], labels) for m in range(model.members))
    torch.testing.assert_close(model.preference_loss(out, labels), expected)


def test_a_member_loss_moves_only_that_members_weights() -> None:
    model = _fitted()
    out = model(*segments(batch=8))
    bradley_terry_loss(out.member_scores[1], torch.tensor([0.0, 1.0, 1.0, 0.0])).backward()
    grad = model.hidden[0].weight.grad
    assert grad[1].abs().sum() > 0
    assert torch.all(grad[0] == 0) and torch.all(grad[2] == 0)


def test_relabeling_reads_the_ensemble_mean_per_step_reward() -> None:
    model = _fitted()
    obs, act, ts, mask = segments(batch=5)
    assert model.markovian
    out = model(obs, act, ts, mask)
    torch.testing.assert_close(model.last_step_rewards(obs, act, ts, mask), out.member_rewards[:, :, -1].mean(0))


def test_rime_asks_for_the_rime_filter_and_the_control_for_none() -> None:
    assert build_model("rime", TINY, OBS_DIM, ACT_DIM).label_filter == "rime"
    assert build_model("mr-ensemble", TINY, OBS_DIM, ACT_DIM).label_filter is None


def test_rime_and_its_control_share_the_architecture_and_state_dict_keys() -> None:
    rime = build_model("rime", TINY, OBS_DIM, ACT_DIM)
    control = build_model("mr-ensemble", TINY, OBS_DIM, ACT_DIM)
    assert rime.state_dict().keys() == control.state_dict().keys()
    control.load_state_dict(rime.state_dict())
    batch = segments(batch=4)
    torch.testing.assert_close(rime.eval()(*batch).score, control.eval()(*batch).score)


def test_forward_blocks_scores_each_block_with_its_own_member_only() -> None:
    model = _fitted()
    m, b = model.members, 2
    blocks = [segments(batch=2 * b, seed=20 + k) for k in range(m)]  # block k: b first then b second segments
    firsts = [tuple(x[:b] for x in blk) for blk in blocks]
    seconds = [tuple(x[b:] for x in blk) for blk in blocks]
    stacked = [torch.cat([f[i] for f in firsts] + [s[i] for s in seconds]) for i in range(4)]  # (2Mb, ...)
    out = model.forward_blocks(*stacked)
    for k, blk in enumerate(blocks):
        own = model(*blk).member_scores[k]  # (2b,) member k on its own block
        torch.testing.assert_close(out.member_scores[k], own)
        torch.testing.assert_close(out.score[k * b:(k + 1) * b], own[:b])
        torch.testing.assert_close(out.score[m * b + k * b:m * b + (k + 1) * b], own[b:])


def test_the_blocked_loss_sums_each_members_loss_on_its_own_block() -> None:
    model = _fitted()
    m, b = model.members, 2
    blocks = [segments(batch=2 * b, seed=30 + k) for k in range(m)]
    stacked = [torch.cat([blk[i][:b] for blk in blocks] + [blk[i][b:] for blk in blocks]) for i in range(4)]
    labels = torch.tensor([0.0, 1.0, 1.0, 0.5, 0.0, 0.0])  # (M*b,), block-major
    expected = sum(bradley_terry_loss(model(*blk).member_scores[k], labels[k * b:(k + 1) * b])
                   for k, blk in enumerate(blocks))
    torch.testing.assert_close(model.preference_loss(model.forward_blocks(*stacked), labels), expected)
    assert model.shuffles == m


def test_relabeling_a_dataset_gives_each_transition_the_ensemble_mean_reward() -> None:
    from prefmoe.relabel.relabel import relabel_rewards
    from tests.conftest import make_dataset

    ds = make_dataset(n_episodes=2, length=12, obs_dim=OBS_DIM, act_dim=ACT_DIM)
    model = _fitted().eval()
    obs, act = torch.from_numpy(ds.observations)[:, None], torch.from_numpy(ds.actions)[:, None]
    ones = torch.ones(len(ds), 1)
    with torch.no_grad():
        direct = model(obs, act, ones.long(), ones.bool()).member_rewards[:, :, 0].mean(0)
    torch.testing.assert_close(torch.from_numpy(relabel_rewards(model, ds, 4)), direct, rtol=1e-5, atol=1e-6)
