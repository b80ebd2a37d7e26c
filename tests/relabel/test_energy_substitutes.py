"""benchmarks/energy_substitutes.py: reward series that add or remove a learned reward's action dependence."""

from __future__ import annotations

from types import ModuleType

import numpy as np
import pytest

from tests.conftest import load_benchmark


@pytest.fixture(scope="module")
def subs() -> ModuleType:
    return load_benchmark("energy_substitutes")


def _toy(n: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(n, 4))
    true = rng.normal(size=n) - 0.3 * np.square(actions).sum(axis=1)  # the task pays effort here, a little
    low_energy = -np.square(actions).sum(axis=1)
    learned = 2.0 * true + 0.8 * (low_energy - low_energy.mean()) / low_energy.std() + 1.5 * actions[:, 0] \
        + 0.3 * rng.normal(size=n)
    return learned, true, actions


def test_the_dose_is_the_learned_reward_s_own_energy_share(subs: ModuleType) -> None:
    learned, true, actions = _toy()
    _, fit = subs.substitutes(learned, true, actions, None, seed=0)
    design = np.stack([subs.zscore(true), subs.zscore(-np.square(actions).sum(1)), np.ones(len(true))], axis=1)
    coef, *_ = np.linalg.lstsq(design, subs.zscore(learned), rcond=None)
    assert fit["dose"] == pytest.approx(coef[1] / coef[0]) and fit["dose"] > 0.1
    _, fixed = subs.substitutes(learned, true, actions, 0.05, seed=0)
    assert fixed["dose"] == 0.05 and fixed["low_energy_coef"] == pytest.approx(fit["low_energy_coef"])


def test_removed_parts_leave_no_linear_dependence_and_added_ones_have_the_dose(subs: ModuleType) -> None:
    learned, true, actions = _toy()
    series, fit = subs.substitutes(learned, true, actions, None, seed=0)
    t, low_energy = subs.zscore(true), subs.zscore(-np.square(actions).sum(1))
    features = subs.action_features(actions)

    def coefs(y: np.ndarray, x: np.ndarray) -> np.ndarray:
        design = np.concatenate([t[:, None], x, np.ones((len(t), 1))], axis=1)
        return np.linalg.lstsq(design, y, rcond=None)[0][1:-1]

    assert abs(coefs(subs.zscore(learned), features)).max() > 0.2  # the toy reward depends on a[0]
    assert abs(coefs(series["learned_minus_action"], features)).max() < 1e-8
    assert abs(coefs(series["learned_minus_energy"], low_energy[:, None])).max() < 1e-8
    assert coefs(series["true_plus_energy"], low_energy[:, None])[0] == pytest.approx(fit["dose"])
    noise = series["true_plus_noise"] - t
    assert noise.std() == pytest.approx(fit["dose"]) and abs(coefs(series["true_plus_noise"], features)).max() < 0.05
    np.testing.assert_allclose(series["true"], t)


def test_a_constant_series_or_a_reward_against_the_task_is_refused(subs: ModuleType) -> None:
    learned, true, actions = _toy()
    with pytest.raises(SystemExit, match="learned reward is constant"):
        subs.substitutes(np.ones_like(learned), true, actions, None, seed=0)
    with pytest.raises(SystemExit, match="does not rise with the true reward"):
        subs.substitutes(-learned, true, actions, None, seed=0)
    series, fit = subs.substitutes(-learned, true, actions, 0.2, seed=0)  # a dose given: no ratio needed
    assert fit["dose"] == 0.2 and np.isfinite(series["learned_minus_action"]).all()
    actions[:, 3] = 0.5  # a constant action dimension: its features are left out, not divided by zero
    assert subs.action_features(actions).shape == (len(actions), 9)
    assert np.isfinite(subs.substitutes(learned, true, actions, None, seed=0)[0]["learned_minus_action"]).all()
