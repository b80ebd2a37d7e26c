from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.rl.evaluate import EVAL_SEED_BASE, EvalResult, eval_seeds, evaluate_policy, mean_interval, wilson_interval
from prefmoe.rl.networks import GaussianActor


def test_wilson_interval_matches_known_values() -> None:
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_mean_interval_is_normal_approximation_over_episodes() -> None:
    values = np.array([1.0, 2.0, 3.0, 4.0])
    lo, hi = mean_interval(values)
    half = 1.959963984540054 * values.std(ddof=1) / 2
    assert (lo, hi) == (pytest.approx(2.5 - half), pytest.approx(2.5 + half))
    assert mean_interval(np.array([7.0])) == (7.0, 7.0)


def test_success_rate_summary_uses_wilson_interval_in_percent() -> None:
    task = get_task("button-press")
    result = EvalResult(task.name, task.metric, returns=[1.0] * 4, lengths=[500] * 4, seeds=[0, 1, 2, 3],
                        successes=[True, False, True, True])
    summary = result.summary(task)
    assert summary["metric"] == "success_rate" and summary["score"] == 75.0
    lo, hi = wilson_interval(3, 4)
    assert summary["ci95"] == [pytest.approx(100 * lo), pytest.approx(100 * hi)]


def test_normalized_score_summary_uses_d4rl_reference_returns() -> None:
    task = get_task("hopper-medium-replay")
    result = EvalResult(task.name, task.metric, returns=[task.ref_max_score, task.ref_min_score], lengths=[1, 1],
                        seeds=[0, 1])
    summary = result.summary(task)
    assert summary["score"] == pytest.approx(50.0)
    assert summary["return_mean"] == pytest.approx((task.ref_max_score + task.ref_min_score) / 2)


def test_eval_seeds_are_disjoint_from_data_seeds_and_between_runs() -> None:
    a, b = eval_seeds(0, 50), eval_seeds(1, 50)
    assert min(a) >= EVAL_SEED_BASE
    assert not set(a) & set(b)


def test_two_evaluations_of_one_policy_agree_exactly_on_hopper() -> None:
    actor = GaussianActor(11, 3, 16, 2, torch.Generator().manual_seed(0))
    task = get_task("hopper-medium-replay")
    first = evaluate_policy(actor, task, n_episodes=2, run_seed=0, max_steps=60)
    second = evaluate_policy(actor, task, n_episodes=2, run_seed=0, max_steps=60)
    other = evaluate_policy(actor, task, n_episodes=2, run_seed=1, max_steps=60)
    assert first.returns == second.returns and first.lengths == second.lengths
    assert first.returns != other.returns
    assert all(0 < n <= 60 for n in first.lengths)


def test_evaluation_without_episodes_raises() -> None:
    actor = GaussianActor(11, 3, 8, 1, torch.Generator())
    with pytest.raises(PrefMoEError, match="at least one episode"):
        evaluate_policy(actor, get_task("hopper-medium"), n_episodes=0)


class _SucceedsOnceEnv:
    """A 10-step env whose info["success"] is truthy only at step 3 (MetaWorld keeps running after success)."""

    action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict]:
        self.t = 0
        return np.zeros(39, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.zeros(39, np.float32), 1.0, False, self.t >= 10, {"success": 1.0 if self.t == 3 else 0.0}

    def close(self) -> None:
        pass


def test_an_episode_succeeds_if_success_is_truthy_at_any_step(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("prefmoe.rl.evaluate.make_env", lambda task, seed=None: _SucceedsOnceEnv())
    actor = GaussianActor(39, 4, 8, 1, torch.Generator())
    result = evaluate_policy(actor, get_task("button-press"), n_episodes=3)
    assert result.successes == [True, True, True] and result.lengths == [10, 10, 10]
    assert result.summary(get_task("button-press"))["score"] == 100.0


def test_evaluate_in_env_on_the_tasks_env_and_seeds_gives_evaluate_policys_episodes() -> None:
    from prefmoe.envs.factory import make_env
    from prefmoe.rl.evaluate import evaluate_in_env

    actor = GaussianActor(11, 3, 16, 2, torch.Generator().manual_seed(0))
    task = get_task("hopper-medium-replay")
    reference = evaluate_policy(actor, task, n_episodes=2, run_seed=0, max_steps=60)
    env = make_env(task, seed=EVAL_SEED_BASE)
    result = evaluate_in_env(actor, env, n_episodes=2, seed=EVAL_SEED_BASE, max_steps=60)
    env.close()
    assert result.returns == reference.returns and result.lengths == reference.lengths
    assert result.seeds == reference.seeds and result.metric == "return"


def test_evaluate_in_env_takes_any_policy_with_sb3s_predict_and_clips_its_actions() -> None:
    from prefmoe.rl.evaluate import evaluate_in_env

    class TooLarge:
        def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
            return np.full(4, 5.0, np.float32), None

    actions: list[np.ndarray] = []
    env = _SucceedsOnceEnv()
    step = env.step
    env.step = lambda a: (actions.append(a), step(a))[1]  # type: ignore[method-assign]
    result = evaluate_in_env(TooLarge(), env, n_episodes=2)
    assert result.lengths == [10, 10] and result.successes == [True, True]
    assert np.all(np.concatenate(actions) == 1.0)


def test_an_eval_results_repr_is_one_short_line() -> None:
    result = EvalResult("hopper", "normalized_score", returns=[1.0] * 500, lengths=[1] * 500, seeds=list(range(500)))
    assert repr(result) == "EvalResult(hopper: 500 episodes, return mean 1.0 +- 0.0)"
