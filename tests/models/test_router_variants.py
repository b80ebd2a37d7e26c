"""PrefMoE's router variants: each config field does what it says, is off by default, and the named variants
resolve to their fields."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from prefmoe.models.base import MODELS
from prefmoe.models.config import ModelConfig
from prefmoe.models.prefmoe import PrefMoE
from prefmoe.models.registry import build_model, model_names
from prefmoe.models.router import Router, balance_loss, gate_entropy, masked_mean, switch_balance_loss
from prefmoe.models.router_variants import ROUTER_VARIANTS
from prefmoe.prefs.pool import PreferencePool
from prefmoe.training.run import resolve_configs
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments


def test_the_default_router_is_the_papers_formula() -> None:
    torch.manual_seed(0)
    moe = PrefMoE(TINY, OBS_DIM, ACT_DIM).eval()
    obs, act, ts, mask = segments(batch=4, pad_left=2)
    out = moe(obs, act, ts, mask)
    from prefmoe.models.attention import attention_mask

    xs, xa = moe.backbone(moe.normalizer(obs), act, ts, attention_mask(mask, causal=True))
    r = moe.router
    g = r.mlp(r.ln(r.w_c(masked_mean(xs + xa, mask)))).softmax(dim=-1)  # Eqs. 5-6
    assert torch.equal(out.gates, g)
    assert out.aux_loss.item() == pytest.approx(TINY.balance_coef * balance_loss(g).item(), rel=1e-6)
    assert not any(k in TINY.to_dict() for k in ("router_input", "router_temperature", "gate_noise"))


def test_a_lower_temperature_gives_sharper_gates_from_the_same_weights() -> None:
    torch.manual_seed(1)
    hot = PrefMoE(TINY, OBS_DIM, ACT_DIM).eval()
    cold = PrefMoE(TINY.replace(router_temperature=0.1), OBS_DIM, ACT_DIM).eval()
    cold.load_state_dict(hot.state_dict())
    batch = segments(batch=16)
    assert gate_entropy(cold(*batch).gates) < 0.5 * gate_entropy(hot(*batch).gates)


def test_gate_noise_acts_in_training_only() -> None:
    torch.manual_seed(2)
    moe = PrefMoE(TINY.replace(gate_noise=1.0), OBS_DIM, ACT_DIM)
    batch = segments(batch=8)
    moe.eval()
    assert torch.equal(moe(*batch).gates, moe(*batch).gates)
    moe.train()
    assert not torch.allclose(moe(*batch).gates, moe(*batch).gates)


def test_stats_router_reads_the_segments_mean_and_std_over_real_steps() -> None:
    router = Router(width=2 * (3 + 2), router_dim=6, experts=3, summary="stats")
    x, a = torch.randn(2, 5, 3), torch.randn(2, 5, 2)
    mask = torch.ones(2, 5, dtype=torch.bool)
    mask[:, :2] = False
    x2, a2 = x.clone(), a.clone()
    x2[:, :2], a2[:, :2] = 100.0, -100.0  # padded steps change nothing
    assert torch.allclose(router(x, a, mask), router(x2, a2, mask))
    shifted = x.clone()
    shifted[..., 0] += 1.0  # a different mean of one feature: a different context
    assert not torch.allclose(router.context(x, a, mask), router.context(shifted, a, mask))


@pytest.mark.parametrize("router_input", ["stats", "embed"])
def test_router_inputs_other_than_the_intra_features_ignore_the_timestep_embedding(router_input: str) -> None:
    torch.manual_seed(3)
    moe = PrefMoE(TINY.replace(router_input=router_input), OBS_DIM, ACT_DIM).eval()
    obs, act, ts, mask = segments(batch=3)
    base = moe(obs, act, ts, mask).context
    with torch.no_grad():
        moe.backbone.embed.timestep.weight.normal_()
    assert torch.allclose(moe(obs, act, ts, mask).context, base, atol=1e-6)
    paper = PrefMoE(TINY, OBS_DIM, ACT_DIM).eval()
    before = paper(obs, act, ts, mask).context
    with torch.no_grad():
        paper.backbone.embed.timestep.weight.normal_()
    assert not torch.allclose(paper(obs, act, ts, mask).context, before, atol=1e-4)


def test_switch_balance_loss_is_one_when_balanced_and_k_when_collapsed() -> None:
    k = 4
    assert switch_balance_loss(torch.eye(k)).item() == pytest.approx(1.0)
    collapsed = torch.zeros(8, k)
    collapsed[:, 0] = 1.0
    assert switch_balance_loss(collapsed).item() == pytest.approx(k)


def test_entropy_term_adds_its_weight_times_the_mean_gate_entropy() -> None:
    torch.manual_seed(4)
    cfg = TINY.replace(gate_entropy_coef=0.3, balance_coef=0.0)
    out = PrefMoE(cfg, OBS_DIM, ACT_DIM).eval()(*segments(batch=5))
    assert out.aux_loss.item() == pytest.approx(0.3 * gate_entropy(out.gates).item(), rel=1e-6)
    assert gate_entropy(torch.full((3, 4), 0.25)).item() == pytest.approx(math.log(4))


def test_router_lr_scale_puts_the_router_in_its_own_optimizer_group() -> None:
    paper = PrefMoE(TINY, OBS_DIM, ACT_DIM)
    assert len(paper.optimizer_groups()) == 1
    fast = PrefMoE(TINY.replace(router_lr_scale=30.0), OBS_DIM, ACT_DIM)
    rest, router = fast.optimizer_groups()
    assert router["lr_scale"] == 30.0 and {id(p) for p in router["params"]} == {id(p) for p in fast.router.parameters()}
    assert len(rest["params"]) + len(router["params"]) == len(list(fast.parameters()))


def test_named_variants_are_registered_and_a_run_resolves_their_fields_under_the_users_overrides() -> None:
    assert set(ROUTER_VARIANTS) <= set(model_names())
    pool = PreferencePool(start0=np.zeros(4, np.int64), start1=np.ones(4, np.int64), label=np.ones(4, np.float32),
                          segment_len=20)
    for name, fields in ROUTER_VARIANTS.items():
        mcfg, _ = resolve_configs(name, "smoke", pool, None, None)
        assert {k: getattr(mcfg, k) for k in fields} == fields, name
        assert isinstance(build_model(name, mcfg, OBS_DIM, ACT_DIM), PrefMoE)
        # a variant whose gates mix likelihoods relabels with its population mixture, the others with their score
        assert MODELS[name].default_reward == ("population" if fields.get("gate_mixes") == "likelihoods" else None)
    mcfg, _ = resolve_configs("prefmoe-router-sharp", "smoke", pool, {"router_temperature": 0.5}, None)
    assert mcfg.router_temperature == 0.5
    assert MODELS["prefmoe"].model_defaults == {}
    assert resolve_configs("prefmoe", "smoke", pool, None, None)[0] == ModelConfig(
        width=32, heads=2, intra_layers=1, inter_layers=1, pt_layers=1, max_timestep=20)


@pytest.mark.parametrize("fields", [{"router_input": "stats"}, {"router_input": "embed"},
                                    {"router_temperature": 0.25}])
def test_a_variants_last_step_reward_equals_its_forward_pass(fields: dict) -> None:
    torch.manual_seed(5)
    moe = PrefMoE(TINY.replace(**fields), OBS_DIM, ACT_DIM).eval()
    batch = segments(batch=3, pad_left=2)
    assert torch.allclose(moe.last_step_rewards(*batch), moe(*batch).rewards[:, -1], atol=1e-5)


def test_gates_that_mix_likelihoods_give_each_pair_the_mixture_of_its_experts_comparisons() -> None:
    torch.manual_seed(6)
    paper = PrefMoE(TINY, OBS_DIM, ACT_DIM).eval()
    mixed = PrefMoE(TINY.replace(gate_mixes="likelihoods"), OBS_DIM, ACT_DIM).eval()
    mixed.load_state_dict({**paper.state_dict(), "gate_load": mixed.gate_load})
    batch = segments(batch=8, pad_left=1)  # 4 pairs: segments 0-3 first, 4-7 second
    out, ref = mixed(*batch), paper(*batch)
    # the forward is the paper's: same gates, rewards, scores and aux loss; only the label likelihood differs
    for name in ("gates", "rewards", "score", "aux_loss"):
        assert torch.equal(getattr(out, name), getattr(ref, name)), name
    assert torch.equal(paper.pair_logits(ref), ref.score[4:] - ref.score[:4])
    g = 0.5 * (out.gates[:4] + out.gates[4:]).double()  # (4, K) the pair's gate
    delta = (out.expert_scores[:, 4:] - out.expert_scores[:, :4]).T.double()  # (4, K)
    p = (g * torch.sigmoid(delta)).sum(dim=1)
    assert torch.allclose(mixed.pair_logits(out).double(), torch.log(p / (1 - p)), atol=1e-5)
    assert not torch.allclose(mixed.pair_logits(out), paper.pair_logits(ref), atol=1e-3)
    # with one expert the two likelihoods are one
    one = PrefMoE(TINY.replace(experts=1, gate_mixes="likelihoods"), OBS_DIM, ACT_DIM).eval()
    out1 = one(*batch)
    assert torch.allclose(one.pair_logits(out1), out1.score[4:] - out1.score[:4], atol=1e-5)
    assert "gate_mixes" not in TINY.to_dict() and mixed.config.to_dict()["gate_mixes"] == "likelihoods"


def test_the_likelihood_variant_relabels_with_one_weighting_of_its_experts_for_every_segment() -> None:
    torch.manual_seed(8)
    cfg = TINY.replace(gate_mixes="likelihoods")
    moe = build_model("prefmoe-router-likelihood", cfg, OBS_DIM, ACT_DIM)
    assert moe.reward_choice == "population" and moe.reward_choices() == (
        "population", "routed", "majority", "expert-0", "expert-1", "expert-2")
    batch = segments(batch=6, pad_left=1)
    moe.train()
    for _ in range(3):  # training forwards move the load toward the batches' mean gate (BatchNorm-style)
        g = moe(*batch).gates.detach().mean(dim=0)
    assert torch.allclose(moe.gate_load, (1 / 3) * 0.9 ** 3 + (1 - 0.9 ** 3) * g, atol=1e-5)
    moe.eval()
    load = moe.gate_load.clone()
    out = moe(*batch)
    assert torch.equal(moe.gate_load, load)  # evaluation leaves it alone
    pi = load / load.sum()
    assert torch.allclose(out.score, torch.einsum("k,kb->b", pi, out.expert_scores), atol=1e-5)
    assert torch.allclose(moe.last_step_rewards(*batch), out.rewards[:, -1], atol=1e-5)
    moe.choose_reward("routed")
    routed = moe(*batch)
    assert torch.allclose(routed.score, torch.einsum("bk,kb->b", routed.gates, routed.expert_scores), atol=1e-5)
    assert torch.allclose(moe.last_step_rewards(*batch), routed.rewards[:, -1], atol=1e-5)
    moe.choose_reward("majority")
    assert torch.equal(moe(*batch).score, out.expert_scores[int(pi.argmax())])
    moe.choose_reward("population")
    assert torch.equal(moe(*batch, gates=torch.eye(3)[[1] * 6]).score, out.expert_scores[1])  # a probe's own gates
    # its likelihood does not depend on the reward it relabels with
    assert torch.equal(moe.pair_logits(out), moe.pair_logits(routed))
    assert MODELS["prefmoe-router-likelihood"].reward_name_problem("routed", 3) is None
    assert "routed" in MODELS["prefmoe-router-likelihood"].reward_name_problem("expert-3", 3)
    # the paper router and the variants that mix scores hold one reward and no load buffer
    paper = PrefMoE(TINY, OBS_DIM, ACT_DIM)
    assert paper.reward_choices() == () and "gate_load" not in paper.state_dict()
    assert MODELS["prefmoe"].reward_name_problem("routed") == "it holds a single reward"


def test_the_uniform_likelihood_control_averages_its_experts_probabilities_and_relabels_with_their_mean() -> None:
    torch.manual_seed(9)
    moe = build_model("prefmoe-uniform-likelihood", TINY.replace(gate_mixes="likelihoods"), OBS_DIM, ACT_DIM)
    moe.train()
    batch = segments(batch=6)
    moe(*batch)
    moe.eval()
    out = moe(*batch)
    assert torch.allclose(out.gates, torch.full((6, 3), 1 / 3))
    assert torch.allclose(moe.gate_load, torch.full((3,), 1 / 3))
    p = torch.sigmoid((out.expert_scores[:, 3:] - out.expert_scores[:, :3]).double()).mean(dim=0)  # (3,)
    assert torch.allclose(moe.pair_logits(out).double(), torch.log(p / (1 - p)), atol=1e-5)
    assert torch.allclose(out.score, out.expert_scores.mean(dim=0), atol=1e-6)
    assert moe.reward_choice == "population" and list(moe.router.parameters()) == []


def test_gates_that_mix_likelihoods_train_through_the_router() -> None:
    torch.manual_seed(7)
    moe = PrefMoE(TINY.replace(gate_mixes="likelihoods"), OBS_DIM, ACT_DIM)
    out = moe(*segments(batch=8))
    moe.preference_loss(out, torch.tensor([1.0, 0.0, 1.0, 0.5])).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in moe.router.mlp.parameters())
