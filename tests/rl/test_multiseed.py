from __future__ import annotations

import copy

import pytest
import torch

from prefmoe.rl.config import IQLConfig
from prefmoe.rl.iql import IQL
from prefmoe.rl.multiseed import StackedIQL
from prefmoe.rl.replay import TransitionBuffer, observation_stats
from tests.conftest import make_dataset

TINY = IQLConfig(steps=300, batch_size=32, hidden_dim=16, expectile=0.7, beta=3.0, device="cpu")
SEEDS = (0, 1, 2)


def _buffer() -> TransitionBuffer:
    ds = make_dataset(n_episodes=4, length=30)
    return TransitionBuffer.from_dataset(ds, ds.rewards, *observation_stats(ds, True))


def _member(buffer: TransitionBuffer, seed: int) -> IQL:
    return IQL(buffer.obs_dim, buffer.act_dim, TINY, torch.Generator().manual_seed(seed), torch.device("cpu"))


def _sample_gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(1000 + seed)


def _assert_member_equals(stack: StackedIQL, member: int, run: IQL, **tol: float) -> None:
    state = stack.member_state_dict(member)
    reference = run.state_dict()
    for net in ("actor", "q", "q_target", "value"):
        for key, value in reference[net].items():
            torch.testing.assert_close(state[net][key], value, msg=f"member {member} {net}.{key}", **tol)


def test_members_start_as_the_single_runs_of_their_seeds() -> None:
    buffer = _buffer()
    stack = StackedIQL([_member(buffer, s) for s in SEEDS])
    for i, seed in enumerate(SEEDS):
        _assert_member_equals(stack, i, _member(buffer, seed), rtol=0.0, atol=0.0)
    assert stack.tensors["q.layers.0.weight"].shape[:2] == (len(SEEDS), 2)  # the twin Q of all: 2S members


def test_each_member_follows_its_separate_run_for_hundreds_of_updates() -> None:
    buffer = _buffer()
    separate = [_member(buffer, s) for s in SEEDS]
    stack = StackedIQL([copy.deepcopy(m) for m in separate])
    gens = [_sample_gen(s) for s in SEEDS]
    stack_gens = [_sample_gen(s) for s in SEEDS]
    stacked_metrics, separate_metrics = [], []
    for step in range(TINY.steps):
        separate_metrics.append(torch.stack([m.update(buffer.sample(TINY.batch_size, g), step)
                                             for m, g in zip(separate, gens, strict=True)]))
        stacked_metrics.append(stack.update(buffer.sample_members(TINY.batch_size, stack_gens), step))
    # losses at every step, and every parameter and Adam moment at the end
    torch.testing.assert_close(torch.stack(stacked_metrics), torch.stack(separate_metrics), rtol=1e-4, atol=1e-5)
    for i, run in enumerate(separate):
        _assert_member_equals(stack, i, run, rtol=1e-4, atol=1e-5)
        moments = stack.member_state_dict(i)["optimizer"]["state"]
        for key, state in run.optimizer.state_dict()["state"].items():
            torch.testing.assert_close(moments[key]["exp_avg"], state["exp_avg"], rtol=1e-3, atol=1e-7)
            assert float(moments[key]["step"]) == float(state["step"]) == TINY.steps
    assert all(torch.equal(a.get_state(), b.get_state()) for a, b in zip(gens, stack_gens, strict=True))
    # the members did learn something different from each other (the comparison is not vacuous)
    assert not torch.allclose(stack.tensors["value.net.0.weight"][0], stack.tensors["value.net.0.weight"][1])


def test_a_member_state_restores_a_single_run_that_continues_alike() -> None:
    buffer = _buffer()
    stack = StackedIQL([_member(buffer, s) for s in SEEDS[:2]])
    gens = [_sample_gen(s) for s in SEEDS[:2]]
    for step in range(20):
        stack.update(buffer.sample_members(TINY.batch_size, gens), step)
    single = _member(buffer, 99)
    single.load_state_dict(stack.member_state_dict(1))
    restacked = StackedIQL([_member(buffer, 98), single])
    restacked.optimizer.load_state_dict(stack.optimizer.state_dict())  # the stacked optimizer round-trips too
    for step in range(20, 25):
        batch = buffer.sample(TINY.batch_size, gens[1])
        torch.testing.assert_close(single.update(batch, step), restacked.update(
            type(batch)(*(f.unsqueeze(0).expand(2, *f.shape) for f in batch)), step)[1], rtol=1e-4, atol=1e-5)


def test_actor_of_a_member_is_a_standalone_policy() -> None:
    buffer = _buffer()
    runs = [_member(buffer, s) for s in SEEDS[:2]]
    for run in runs:
        run.actor.obs_mean.fill_(2.0)
        run.actor.obs_std.fill_(3.0)
    stack = StackedIQL(runs)
    actor = stack.actor(1)
    obs = torch.randn(4, buffer.obs_dim)
    expected = runs[1].actor.mean((obs - 2.0) / 3.0)
    torch.testing.assert_close(actor.act(obs), expected)
    actor.net[0].weight.data.zero_()  # a copy: the stack is untouched
    assert stack.tensors["actor.net.0.weight"][1].abs().sum() > 0


def test_members_must_be_at_the_same_optimizer_step() -> None:
    buffer = _buffer()
    a, b = _member(buffer, 0), _member(buffer, 1)
    gen = _sample_gen(0)
    for step in range(2):
        a.update(buffer.sample(TINY.batch_size, gen), step)
    b.update(buffer.sample(TINY.batch_size, gen), 0)
    with pytest.raises(Exception, match="different optimizer steps"):
        StackedIQL([a, b])



@pytest.mark.slow
def test_compiled_stack_matches_the_uncompiled_one() -> None:
    buffer = _buffer()
    fast_config = TINY.replace(compile=True)
    stack = StackedIQL([_member(buffer, s) for s in SEEDS])
    fast = StackedIQL([IQL(buffer.obs_dim, buffer.act_dim, fast_config, torch.Generator().manual_seed(s),
                           torch.device("cpu")) for s in SEEDS])
    gens, fast_gens = [_sample_gen(s) for s in SEEDS], [_sample_gen(s) for s in SEEDS]
    for step in range(10):
        torch.testing.assert_close(fast.update(buffer.sample_members(TINY.batch_size, fast_gens), step),
                                   stack.update(buffer.sample_members(TINY.batch_size, gens), step),
                                   rtol=1e-4, atol=1e-5)
    assert fast.losses.failure is None and fast.losses.compiled_calls == 10  # the vmapped losses, one graph
    for key, value in stack.tensors.items():
        torch.testing.assert_close(fast.tensors[key], value, rtol=1e-4, atol=1e-5, msg=key)
