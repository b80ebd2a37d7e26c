from __future__ import annotations

import copy
import math
from dataclasses import replace

import pytest
import torch

from prefmoe.rl.config import IQLConfig
from prefmoe.rl.iql import IQL, advantage_weights, cosine_lr, expectile_loss
from prefmoe.rl.replay import TransitionBuffer, observation_stats
from tests.conftest import make_dataset

TINY = IQLConfig(steps=100, batch_size=32, hidden_dim=16, expectile=0.7, beta=3.0, device="cpu")


def _setup(config: IQLConfig = TINY, seed: int = 0) -> tuple[IQL, TransitionBuffer, torch.Generator]:
    ds = make_dataset(n_episodes=4, length=30)
    mean, std = observation_stats(ds, True)
    buffer = TransitionBuffer.from_dataset(ds, ds.rewards, mean, std)
    algo = IQL(ds.obs_dim, ds.act_dim, config, torch.Generator().manual_seed(seed), torch.device("cpu"))
    return algo, buffer, torch.Generator().manual_seed(seed + 1)


def test_expectile_loss_weights_positive_errors_by_tau_and_negative_by_one_minus_tau() -> None:
    assert expectile_loss(torch.tensor([2.0]), 0.7).item() == pytest.approx(0.7 * 4)
    assert expectile_loss(torch.tensor([-2.0]), 0.7).item() == pytest.approx(0.3 * 4)
    assert expectile_loss(torch.tensor([1.0, -3.0]), 0.9).item() == pytest.approx((0.9 * 1 + 0.1 * 9) / 2)


def test_expectile_loss_at_one_half_is_half_the_mse() -> None:
    diff = torch.tensor([0.5, -1.5, 2.0])
    assert expectile_loss(diff, 0.5).item() == pytest.approx(0.5 * diff.square().mean().item())


def test_advantage_weights_are_exp_beta_adv_clipped_at_max_weight() -> None:
    adv = torch.tensor([-1.0, 0.0, 0.5, 10.0])
    w = advantage_weights(adv, beta=3.0, max_weight=100.0)
    assert w[:3].tolist() == pytest.approx([math.exp(-3.0), 1.0, math.exp(1.5)])
    assert w[3].item() == 100.0


def test_advantage_weights_carry_no_gradient_to_the_critics() -> None:
    adv = torch.tensor([0.3], requires_grad=True)
    assert not advantage_weights(adv, 3.0, 100.0).requires_grad


def test_cosine_lr_decays_from_base_to_zero() -> None:
    assert cosine_lr(3e-4, 0, 100) == pytest.approx(3e-4)
    assert cosine_lr(3e-4, 50, 100) == pytest.approx(1.5e-4)
    assert cosine_lr(3e-4, 100, 100) == pytest.approx(0.0, abs=1e-12)


def test_update_returns_finite_metrics_and_twin_q_has_two_members() -> None:
    algo, buffer, gen = _setup()
    batch = buffer.sample(32, gen)
    assert algo.q(batch.obs_act).shape == (2, 32)
    assert algo.value(batch.obs).shape == (32,)
    assert algo.actor.mean(batch.obs).shape == (32, buffer.act_dim)
    metrics = algo.update(batch, 0)
    assert metrics.shape == (len(IQL.metric_names),)
    assert torch.isfinite(metrics).all()


def test_advantages_use_the_target_critic_and_train_only_the_value() -> None:
    algo, buffer, gen = _setup()
    for step in range(20):  # move Q away from its target, so the two critics give different advantages
        algo.update(buffer.sample(32, gen), step)
    batch = buffer.all_rows()
    algo.optimizer.zero_grad(set_to_none=True)  # the last update's gradients
    adv = algo.nets.advantages(batch)
    with torch.no_grad():
        expected = algo.q_target(batch.obs_act).amin(0) - algo.value(batch.obs)
        online = algo.q(batch.obs_act).amin(0) - algo.value(batch.obs)
    torch.testing.assert_close(adv.detach(), expected)
    assert (online - expected).abs().max() > 1e-4
    adv.sum().backward()
    assert all(p.grad is not None for p in algo.value.parameters())
    assert all(p.grad is None for p in algo.q_target.parameters()) and all(p.grad is None for p in algo.q.parameters())
    # the metrics of an update report the mean of these advantages
    _, metrics = algo.nets(batch)
    assert metrics[4].item() == pytest.approx(expected.mean().item(), rel=1e-5, abs=1e-6)


def test_target_critic_moves_toward_q_by_polyak_rate() -> None:
    algo, buffer, gen = _setup()
    before = copy.deepcopy(algo.q_target.state_dict())
    algo.update(buffer.sample(32, gen), 0)
    for name, q_param in algo.q.state_dict().items():
        expected = before[name] + TINY.polyak * (q_param - before[name])
        torch.testing.assert_close(algo.q_target.state_dict()[name], expected)


def test_actor_lr_follows_the_cosine_schedule_and_critics_keep_theirs() -> None:
    algo, buffer, gen = _setup()
    algo.update(buffer.sample(32, gen), 50)
    lrs = [g["lr"] for g in algo.optimizer.param_groups]
    assert lrs[:2] == [TINY.lr, TINY.lr]
    assert lrs[2] == pytest.approx(TINY.lr / 2)


def test_fused_update_equals_corl_three_step_sequence() -> None:
    """One backward over the summed losses == CORL's V step, Q step, Polyak, actor step with three Adams."""
    algo, buffer, gen = _setup()
    ref = copy.deepcopy(algo)
    opts = [torch.optim.Adam(m.parameters(), lr=TINY.lr, foreach=False) for m in (ref.value, ref.q, ref.actor)]
    for step in range(5):
        batch = buffer.sample(32, gen)
        algo.update(batch, step)
        with torch.no_grad():
            next_v = ref.value(batch.next_obs)
            target_q = ref.q_target(batch.obs_act).min(0).values
        adv = target_q - ref.value(batch.obs)
        opts[0].zero_grad()
        expectile_loss(adv, 0.7).backward()
        opts[0].step()
        target = batch.rewards + TINY.discount * (1 - batch.dones) * next_v
        opts[1].zero_grad()
        (ref.q(batch.obs_act) - target).square().mean().backward()
        opts[1].step()
        with torch.no_grad():
            for t, p in zip(ref.q_target.parameters(), ref.q.parameters(), strict=True):
                t.lerp_(p, TINY.polyak)
        for group in opts[2].param_groups:
            group["lr"] = cosine_lr(TINY.lr, step, TINY.steps)
        opts[2].zero_grad()
        (-(advantage_weights(adv, 3.0, 100.0) * ref.actor.log_prob(batch.obs, batch.actions)).mean()).backward()
        opts[2].step()
    for mine, theirs in ((algo.q, ref.q), (algo.value, ref.value), (algo.actor, ref.actor),
                         (algo.q_target, ref.q_target)):
        for a, b in zip(mine.parameters(), theirs.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_same_seed_gives_identical_initial_networks() -> None:
    a, _, _ = _setup(seed=3)
    b, _, _ = _setup(seed=3)
    c, _, _ = _setup(seed=4)
    wa, wb, wc = (x.actor.net[0].weight for x in (a, b, c))
    assert torch.equal(wa, wb)
    assert not torch.equal(wa, wc)


def _params(algo: IQL) -> list[torch.Tensor]:
    return [t.detach().clone() for t in algo.tensors().values()]


def test_update_survives_cleared_gradients_and_a_reloaded_optimizer() -> None:
    algo, buffer, gen = _setup()
    ref = copy.deepcopy(algo)
    ref_gen = copy.deepcopy(gen)
    for step in range(3):
        algo.update(buffer.sample(32, gen), step)
        ref.update(buffer.sample(32, ref_gen), step)
    algo.optimizer.zero_grad(set_to_none=True)
    for step in range(3, 5):
        algo.update(buffer.sample(32, gen), step)
        ref.update(buffer.sample(32, ref_gen), step)
    algo.load_state_dict(copy.deepcopy(algo.state_dict()))
    for step in range(5, 7):
        algo.update(buffer.sample(32, gen), step)
        ref.update(buffer.sample(32, ref_gen), step)
    assert all(torch.equal(a, b) for a, b in zip(_params(algo), _params(ref), strict=True))


def test_a_failing_compile_falls_back_to_the_uncompiled_update(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(fn: object, **_: object) -> object:
        def fail(*args: object) -> None:
            raise RuntimeError("no compiler here")
        return fail

    monkeypatch.setattr(torch, "compile", broken)
    algo, buffer, gen = _setup(replace(TINY, compile=True))
    ref, _, _ = _setup()
    ref_gen = copy.deepcopy(gen)
    with pytest.warns(UserWarning, match="torch.compile of the update failed"):
        algo.update(buffer.sample(32, gen), 0)
    assert algo.losses.failure == "RuntimeError: no compiler here" and algo.losses.compiled_calls == 0
    ref.update(buffer.sample(32, ref_gen), 0)
    algo.update(buffer.sample(32, gen), 1)
    ref.update(buffer.sample(32, ref_gen), 1)
    assert all(torch.equal(a, b) for a, b in zip(_params(algo), _params(ref), strict=True))


@pytest.mark.slow
def test_compiled_update_matches_the_uncompiled_one() -> None:
    algo, buffer, gen = _setup(replace(TINY, compile=True))
    ref, _, _ = _setup()
    ref_gen = copy.deepcopy(gen)
    for step in range(20):
        torch.testing.assert_close(algo.update(buffer.sample(32, gen), step), ref.update(buffer.sample(32, ref_gen),
                                                                                          step), rtol=1e-4, atol=1e-5)
    assert algo.losses.failure is None and algo.losses.compiled_calls == 20  # compiled, whole graph, every update
    for a, b in zip(_params(algo), _params(ref), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


