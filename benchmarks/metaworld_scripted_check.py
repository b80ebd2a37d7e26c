"""Does the evaluation environment of a MetaWorld task match its data? Drive MetaWorld's scripted expert through the
evaluation path of a policy run and report its success rate.

A policy run evaluates in `make_env(task, seed=EVAL_SEED_BASE + 1000 * run_seed)` with the reset seeds
`eval_seeds(run_seed, n)`; this script rolls the task's scripted policy (the clean end of the data's behaviour)
through the same environment and seeds with `evaluate_in_env`. A scripted success rate near 100% says the
environment, its goal sampling and the success test are the ones the data was collected in, so a policy scoring 0
there failed to learn rather than being scored wrongly.

`--scales` also drives the expert with every action multiplied by a factor. A Gaussian policy fitted to data in
which a share epsilon of the actions was replaced by uniform random ones (the builder's recipe) has the mean
(1 - epsilon) x the expert's action wherever both kinds occur, since the uniform actions average to zero: a task
whose scaled expert fails cannot be imitated from such data by BC, nor by IQL while its advantage weights stay
near 1.

    .venv/bin/python benchmarks/metaworld_scripted_check.py door-open button-press --episodes 10
    .venv/bin/python benchmarks/metaworld_scripted_check.py door-open button-press --scales 1 0.8 0.6 0.4
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.atomic import write_json
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import METAWORLD, get_task
from prefmoe.rl.evaluate import EVAL_SEED_BASE, eval_seeds, evaluate_in_env


class ScriptedPolicy:
    """MetaWorld's scripted expert for one task with SB3's `predict`."""

    def __init__(self, env_id: str, scale: float = 1.0) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        self.policy = ENV_POLICY_MAP[env_id]()
        self.scale = scale

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        action = self.scale * np.clip(np.asarray(self.policy.get_action(obs), dtype=np.float32), -1.0, 1.0)
        return action, None


def check(task_name: str, episodes: int, run_seed: int, scale: float = 1.0) -> dict[str, Any]:
    task = get_task(task_name)
    if task.domain != METAWORLD:
        raise SystemExit(f"{task_name} is not a MetaWorld task")
    env = make_env(task, seed=EVAL_SEED_BASE + 1000 * run_seed)
    first = eval_seeds(run_seed, 1)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MetaWorld warns about its observation-space bounds on every reset
        result = evaluate_in_env(ScriptedPolicy(task.env_id, scale), env, n_episodes=episodes, seed=first,
                                 max_steps=task.horizon)
    env.close()
    return {"task": task_name, "episodes": episodes, "run_seed": run_seed, "scale": scale,
            "success_rate": float(np.mean(result.successes)), "return_mean": float(np.mean(result.returns))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", nargs="+")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--run-seed", type=int, default=0, help="the policy run's seed whose evaluation to mirror")
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0],
                        help="drive the expert with its actions (clipped to [-1, 1]) times each factor")
    parser.add_argument("--out", type=Path, help="write the rows as JSON")
    args = parser.parse_args()
    rows = [check(t, args.episodes, args.run_seed, s) for t in args.tasks for s in args.scales]
    for r in rows:
        print(f"{r['task']}, actions x {r['scale']:g}: scripted policy success {100 * r['success_rate']:.0f}% over "
              f"{r['episodes']} evaluation episodes, mean return {r['return_mean']:.0f}")
    if args.out:
        write_json(args.out, {"rows": rows})


if __name__ == "__main__":
    main()
