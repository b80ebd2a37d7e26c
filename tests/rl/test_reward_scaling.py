from __future__ import annotations

import numpy as np
import pytest

from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.rl.reward_scaling import PT_SHIFT, fit_reward_scaling
from tests.conftest import make_dataset


def test_corl_scales_locomotion_rewards_by_horizon_over_return_range() -> None:
    ds = make_dataset()
    returns = ds.episode_returns()
    scaling = fit_reward_scaling("corl", ds, get_task("hopper-medium-replay"))
    assert scaling.scale == pytest.approx(1000 / (returns.max() - returns.min()))
    assert scaling.shift == 0.0
    scaled = ds.episode_returns(scaling.apply(ds.rewards))
    assert scaled.max() - scaled.min() == pytest.approx(1000, rel=1e-4)


def test_pt_adds_half_per_step_on_locomotion_but_not_on_metaworld() -> None:
    ds = make_dataset()
    corl = fit_reward_scaling("corl", ds, get_task("walker2d-medium-replay"))
    pt = fit_reward_scaling("pt", ds, get_task("walker2d-medium-replay"))
    assert pt.scale == corl.scale and pt.shift == PT_SHIFT
    np.testing.assert_allclose(pt.apply(ds.rewards), corl.apply(ds.rewards) + 0.5, rtol=1e-6)
    assert fit_reward_scaling("pt", ds, get_task("button-press")).shift == 0.0


def test_antmaze_subtracts_one_and_none_keeps_rewards() -> None:
    ds = make_dataset()
    np.testing.assert_allclose(fit_reward_scaling("corl", ds, get_task("antmaze-medium-play")).apply(ds.rewards),
                               ds.rewards - 1, rtol=1e-6)
    np.testing.assert_array_equal(fit_reward_scaling("none", ds, get_task("hopper-medium")).apply(ds.rewards),
                                  ds.rewards)


def test_constant_episode_returns_raise_naming_the_dataset() -> None:
    ds = make_dataset()  # episodes of 40 steps: +1, -1, ... sums to 0 in every one
    flat = ds.with_rewards(np.tile([1.0, -1.0], ds.n_transitions // 2))
    with pytest.raises(PrefMoEError, match="toy: every episode has the same return"):
        fit_reward_scaling("corl", flat, get_task("hopper-medium"))


@pytest.mark.parametrize(("name", "shift"), [("corl", 0.0), ("pt", PT_SHIFT)])
def test_a_constant_reward_keeps_scale_one_and_the_shift(name: str, shift: float) -> None:
    # the `zero` control: every return is the same, but a constant reward needs no return range
    ds = make_dataset().with_rewards(np.zeros(240))
    scaling = fit_reward_scaling(name, ds, get_task("hopper-medium"))
    assert (scaling.scale, scaling.shift) == (1.0, shift)
    assert fit_reward_scaling(name, ds, get_task("antmaze-medium-play")).shift == -1.0


def test_unknown_scaling_name_raises() -> None:
    with pytest.raises(PrefMoEError, match="unknown reward scaling 'x'"):
        fit_reward_scaling("x", make_dataset(), get_task("hopper-medium"))
