from __future__ import annotations

import numpy as np
import pytest

from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.criteria import (
    CRITERIA,
    dataset_domain,
    segment_criteria,
    teacher_labels,
    teacher_tie_threshold,
)
from prefmoe.prefs.sampling import segment_returns
from tests.prefs.toy_locomotion import make_locomotion_dataset

LOCO = CRITERIA["locomotion"]


def _dataset(obs: np.ndarray, act: np.ndarray, rew: np.ndarray, env_id: str, infos: dict | None = None,
             next_obs: np.ndarray | None = None) -> OfflineDataset:
    n = obs.shape[0]
    timeouts = np.zeros(n, bool)
    timeouts[-1] = True
    return OfflineDataset(obs.astype(np.float32), act.astype(np.float32), rew.astype(np.float32),
                          (obs if next_obs is None else next_obs).astype(np.float32), np.zeros(n, bool), timeouts,
                          infos=infos or {}, metadata={"env_id": env_id}, source="hand-made")


def test_locomotion_forward_term_is_recovered_from_rewards_without_infos() -> None:
    ds = make_locomotion_dataset(n_episodes=8, length=60)
    starts = ds.segment_starts(20)[::7]
    crit = segment_criteria(ds, starts, 20)
    idx = starts[:, None] + np.arange(20)
    speed = ds.observations[idx][..., 5]  # the toy's forward velocity
    np.testing.assert_allclose(crit.per_step[..., LOCO.index("forward")], speed, atol=1e-4)


def test_locomotion_forward_term_prefers_infos_reward_forward() -> None:
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(30, 11)), rng.uniform(-1, 1, size=(30, 3))
    forward = rng.normal(size=30)
    ds = _dataset(obs, act, rng.normal(size=30), "Hopper-v5", infos={"reward_forward": forward})
    crit = segment_criteria(ds, np.array([0, 5]), 10)
    np.testing.assert_allclose(crit.per_step[0, :, LOCO.index("forward")], forward[:10], atol=1e-6)


def test_energy_is_negated_sum_of_squared_actions_and_smoothness_starts_at_zero() -> None:
    ds = make_locomotion_dataset(n_episodes=4, length=50)
    crit = segment_criteria(ds, np.array([3, 60]), 10)
    a = ds.actions[3:13].astype(np.float64)
    np.testing.assert_allclose(crit.per_step[0, :, LOCO.index("energy")], -(a**2).sum(axis=1), rtol=1e-6)
    smooth = crit.per_step[0, :, LOCO.index("smoothness")]
    assert smooth[0] == 0.0
    np.testing.assert_allclose(smooth[1:], -np.linalg.norm(np.diff(a, axis=0), axis=1), rtol=1e-6)


def test_posture_is_best_when_upright_at_nominal_height() -> None:
    obs = np.zeros((20, 11))
    obs[:, 0] = 1.25
    obs[10:, 0] = 0.9  # crouched
    obs[10:, 1] = 0.3  # tilted
    ds = _dataset(obs, np.zeros((20, 3)), np.ones(20), "Hopper-v5")
    crit = segment_criteria(ds, np.array([0, 10]), 10).totals
    assert crit[0, LOCO.index("posture")] == pytest.approx(0.0, abs=1e-6)
    assert crit[1, LOCO.index("posture")] < -5.0


def test_discounting_with_gamma_one_equals_totals_and_weights_late_steps_more() -> None:
    ds = make_locomotion_dataset(n_episodes=4, length=50)
    crit = segment_criteria(ds, np.array([0, 50, 100]), 20)
    np.testing.assert_allclose(crit.discounted(1.0), crit.totals)
    w = 0.9 ** np.arange(19, -1, -1)
    np.testing.assert_allclose(crit.discounted(0.9), np.einsum("btk,t->bk", crit.per_step, w))


def test_metaworld_success_marks_the_first_success_and_earlier_is_better() -> None:
    rng = np.random.default_rng(1)
    success = np.zeros(40)
    success[5:20] = 1.0  # segment [0, 20): first success at 5; segment [20, 40): never
    success[28:] = 1.0  # segment [20, 40): first success at step 8
    ds = _dataset(rng.normal(size=(40, 39)), rng.uniform(-1, 1, size=(40, 4)), rng.normal(size=40),
                  "button-press-v3", infos={"success": success})
    crit = segment_criteria(ds, np.array([0, 20]), 20)
    names = CRITERIA["metaworld"]
    assert crit.names == names
    np.testing.assert_allclose(crit.totals[:, names.index("success")], [1.0, 1.0])
    early, late = crit.totals[:, names.index("time_to_success")]
    assert early == pytest.approx(15 / 20) and late == pytest.approx(12 / 20)


def test_metaworld_without_success_info_raises_a_clear_error() -> None:
    rng = np.random.default_rng(1)
    ds = _dataset(rng.normal(size=(20, 39)), rng.uniform(-1, 1, size=(20, 4)), rng.normal(size=20), "door-open-v3")
    with pytest.raises(PrefMoEError, match="infos/success"):
        segment_criteria(ds, np.array([0]), 10)


def test_antmaze_progress_reach_and_efficiency_on_a_straight_walk() -> None:
    n = 20
    obs = np.zeros((n, 29))
    obs[:, 0] = np.arange(n) * 0.5  # walks along x toward the goal at x = 10
    next_obs = obs.copy()
    next_obs[:, 0] += 0.5
    goal = np.tile([10.0, 0.0], (n, 1))
    ds = _dataset(obs, np.zeros((n, 8)), np.zeros(n), "AntMaze_Medium-v5", infos={"goal": goal}, next_obs=next_obs)
    assert dataset_domain(ds) == "antmaze"
    crit = segment_criteria(ds, np.array([0]), 20)
    names = CRITERIA["antmaze"]
    assert crit.totals[0, names.index("goal_progress")] == pytest.approx(10.0)
    assert crit.totals[0, names.index("reach")] == 1.0
    assert crit.totals[0, names.index("path_efficiency")] == pytest.approx(1.0)


def test_antmaze_without_goal_info_raises_a_clear_error() -> None:
    ds = _dataset(np.zeros((10, 29)), np.zeros((10, 8)), np.zeros(10), "AntMaze_Large-v5")
    with pytest.raises(PrefMoEError, match="infos/goal"):
        segment_criteria(ds, np.array([0]), 5)


def test_domain_comes_from_env_id_and_an_unknown_env_raises() -> None:
    assert dataset_domain(make_locomotion_dataset(n_episodes=2)) == "locomotion"
    unknown = _dataset(np.zeros((10, 3)), np.zeros((10, 1)), np.zeros(10), "Pendulum-v1")
    with pytest.raises(PrefMoEError, match="Pendulum-v1"):
        dataset_domain(unknown)


def test_teacher_ties_scale_with_segment_length_and_follow_return_differences() -> None:
    assert teacher_tie_threshold("locomotion", 200) == pytest.approx(10.0)  # Uni-RLHF's threshold
    assert teacher_tie_threshold("locomotion", 50) == pytest.approx(2.5)
    assert teacher_tie_threshold("antmaze", 200) == 0.0
    ds = make_locomotion_dataset(n_episodes=10, length=60)
    starts = ds.segment_starts(20)
    rng = np.random.default_rng(0)
    s0, s1 = rng.choice(starts, 300), rng.choice(starts, 300)
    gt = teacher_labels(ds, s0, s1, 20, "locomotion")
    d = segment_returns(ds, s1, 20) - segment_returns(ds, s0, 20)
    assert np.all(gt[np.abs(d) <= 1.0] == 0.5)
    assert np.all(gt[d > 1.0] == 1.0) and np.all(gt[d < -1.0] == 0.0)
