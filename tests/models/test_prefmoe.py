import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models.prefmmt import PrefMMT
from prefmoe.models.prefmoe import PrefMoE, load_prefmmt_state
from prefmoe.models.router import Router, balance_loss, masked_mean
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments


def test_k1_prefmoe_with_prefmmt_weights_matches_its_outputs_and_gradients() -> None:
    torch.manual_seed(0)
    mmt = PrefMMT(TINY, OBS_DIM, ACT_DIM)
    mmt.normalizer.mean.normal_()
    moe = PrefMoE(TINY.replace(experts=1), OBS_DIM, ACT_DIM)
    load_prefmmt_state(moe, mmt.state_dict())
    batch = segments(batch=4, length=8, pad_left=2)
    a, b = mmt(*batch), moe(*batch)
    assert torch.allclose(a.rewards, b.rewards, atol=1e-5) and torch.allclose(a.score, b.score, atol=1e-5)
    assert b.aux_loss.item() == 0.0 and torch.all(b.gates == 1.0)
    a.score.square().sum().backward()
    (b.score.square().sum() + b.aux_loss).backward()
    moe_params = dict(moe.named_parameters())
    for name, p in mmt.named_parameters():
        twin = moe_params["experts." + name[len("inter."):] if name.startswith("inter.") else name]
        assert torch.allclose(p.grad, twin.grad[0] if name.startswith("inter.") else twin.grad, atol=1e-5), name


def test_each_batched_expert_equals_a_single_encoder_with_its_weights() -> None:
    torch.manual_seed(1)
    moe = PrefMoE(TINY, OBS_DIM, ACT_DIM).eval()
    batch = segments(batch=3, length=8, pad_left=1)
    for k in range(TINY.experts):
        mmt = PrefMMT(TINY, OBS_DIM, ACT_DIM).eval()
        state = {n: p for n, p in moe.state_dict().items() if not n.startswith(("experts.", "router."))}
        state |= {"inter." + n[len("experts."):]: p[k] for n, p in moe.state_dict().items() if n.startswith("experts.")}
        mmt.load_state_dict(state)
        one_hot = torch.nn.functional.one_hot(torch.full((3,), k), TINY.experts).float()
        assert torch.allclose(moe(*batch, gates=one_hot).rewards, mmt(*batch).rewards, atol=1e-5)


def test_mixture_reward_and_score_are_gate_weighted_sums_of_expert_outputs() -> None:
    torch.manual_seed(2)
    moe = PrefMoE(TINY, OBS_DIM, ACT_DIM).eval()
    batch = segments(batch=2, length=6)
    eye = torch.eye(TINY.experts)
    per_expert = torch.stack([moe(*batch, gates=eye[k].expand(2, -1)).rewards for k in range(TINY.experts)])
    out = moe(*batch)
    assert torch.allclose(out.rewards, torch.einsum("bk,kbt->bt", out.gates, per_expert), atol=1e-5)
    assert torch.allclose(out.score, torch.einsum("bk,kb->b", out.gates, per_expert.sum(-1)), atol=1e-5)


def test_router_gates_are_a_distribution_per_segment() -> None:
    out = PrefMoE(TINY, OBS_DIM, ACT_DIM)(*segments(batch=5, pad_left=2))
    assert out.gates.shape == (5, TINY.experts)
    assert torch.all(out.gates > 0) and torch.allclose(out.gates.sum(-1), torch.ones(5), atol=1e-6)


def test_router_mean_runs_over_real_steps_only() -> None:
    router = Router(width=4, router_dim=6, experts=3)
    x = torch.randn(1, 5, 4)
    mask = torch.tensor([[False, False, True, True, True]])
    x2 = x.clone()
    x2[:, :2] = 100.0
    assert torch.allclose(router(x, x, mask), router(x2, x2, mask))
    assert torch.allclose(masked_mean(x, mask), x[:, 2:].mean(1))


def test_balance_loss_is_zero_when_balanced_and_grows_with_collapse() -> None:
    balanced = torch.tensor([[0.7, 0.1, 0.2], [0.1, 0.6, 0.3], [0.2, 0.3, 0.5]])
    assert balance_loss(balanced).abs().item() < 1e-12
    collapsed = torch.tensor([[1.0, 0.0, 0.0]] * 3)
    assert balance_loss(collapsed).item() == pytest.approx((2 / 3) ** 2 + 2 * (1 / 3) ** 2)


def test_aux_loss_is_lambda_times_balance_loss() -> None:
    moe = PrefMoE(TINY.replace(balance_coef=0.5), OBS_DIM, ACT_DIM)
    out = moe(*segments())
    assert out.aux_loss.item() == pytest.approx(0.5 * balance_loss(out.gates).item(), rel=1e-5)


def test_loading_a_mismatched_prefmmt_state_raises() -> None:
    mmt = PrefMMT(TINY.replace(width=8), OBS_DIM, ACT_DIM)
    with pytest.raises(PrefMoEError, match="shape"):
        load_prefmmt_state(PrefMoE(TINY.replace(experts=1), OBS_DIM, ACT_DIM), mmt.state_dict())
