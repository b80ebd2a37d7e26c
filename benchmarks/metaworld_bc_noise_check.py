"""Why behaviour cloning fails on a MetaWorld dataset: clone its successful episodes with and without their random
actions, then trace the cloned policy against the scripted expert along its own rollout.

The builder replaces each scripted action by a uniform random one with probability epsilon. If BC on the
successful episodes' scripted actions alone succeeds while BC on the same episodes with their random actions fails,
the random actions (not the amount of data, the network or the evaluation) are what the policy cannot be fitted
through. The trace shows how it fails: the cloned mean action against the expert's at the states it visits.

    .venv/bin/python benchmarks/metaworld_bc_noise_check.py door-open --steps 30000 \
        --out benchmarks/results/metaworld_bc_noise_door_open.json
"""

from __future__ import annotations

import argparse
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.atomic import write_json
from prefmoe.data.build_metaworld import SCRIPTED_GAIN_WARNING
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.locate import DataLocator, load_dataset
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import METAWORLD, get_task
from prefmoe.experiments.pipeline import find_or_build_dataset
from prefmoe.rl.config import preset_config
from prefmoe.rl.evaluate import EVAL_SEED_BASE, eval_seeds
from prefmoe.rl.policy_run import load_policy, train_policy


def subset(data: OfflineDataset, keep: np.ndarray) -> OfflineDataset:
    """The rows `keep` (BC does not bootstrap, so rows cut out of an episode do no harm)."""
    return OfflineDataset(data.observations[keep], data.actions[keep], data.rewards[keep],
                          data.next_observations[keep], data.terminals[keep], data.timeouts[keep],
                          {k: v[keep] for k, v in data.infos.items()}, dict(data.metadata))


def trace(run_dir: Path, task_name: str, steps: int, every: int) -> list[dict[str, Any]]:
    """The cloned mean action and the expert's at every `every`-th state of one evaluation rollout."""
    from metaworld.policies import ENV_POLICY_MAP

    task = get_task(task_name)
    actor, _ = load_policy(run_dir)
    actor.eval()
    expert = ENV_POLICY_MAP[task.env_id]()
    env = make_env(task, seed=EVAL_SEED_BASE)
    obs, _ = env.reset(seed=eval_seeds(0, 1)[0])
    rows = []
    for t in range(steps):
        action, _ = actor.predict(obs, deterministic=True)
        if t % every == 0:
            rows.append({"t": t, "hand": np.round(obs[:3], 3).tolist(), "policy": np.round(action, 2).tolist(),
                         "expert": np.round(np.clip(expert.get_action(obs), -1, 1), 2).tolist()})
        obs, _, terminated, truncated, _ = env.step(np.clip(action, -1.0, 1.0))
        if terminated or truncated:
            break
    env.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--steps", type=int, default=30000, help="BC updates per run")
    parser.add_argument("--work", type=Path, help="folder for the runs (default: a temporary one)")
    parser.add_argument("--out", type=Path, help="write the rows as JSON")
    args = parser.parse_args()
    task = get_task(args.task)
    if task.domain != METAWORLD:
        raise SystemExit(f"{args.task} is not a MetaWorld task")
    path = find_or_build_dataset(task, DataLocator.from_env(os.environ), progress=False)
    data = load_dataset(path)
    succeeded = data.episode_successes()
    in_success = succeeded[data.episode_index()]
    random = data.infos["random_action"].astype(bool)
    work = args.work or Path(tempfile.mkdtemp(prefix="bc-noise-"))
    config = preset_config("cpu", algo="bc", steps=args.steps, seed=0, device="cpu", eval_every=10000,
                           eval_episodes=10, final_eval_episodes=20)
    rows = []
    for folder, name, keep in (("clean", "successful episodes, scripted actions only", in_success & ~random),
                               ("noisy", "successful episodes, with their random actions", in_success)):
        run = work / folder
        result = train_policy(subset(data, keep), run, config, task=task, progress=False)
        with warnings.catch_warnings():  # the trace asks the scripted policy for its action at every step
            warnings.filterwarnings("ignore", message=SCRIPTED_GAIN_WARNING, category=UserWarning)
            steps = trace(run, args.task, 200, 20)
        rows.append({"data": name, "transitions": int(keep.sum()),
                     "random_share": float(random[keep].mean()), "bc_updates": args.steps,
                     "success_final": result["score"], "evaluations": result["evaluations"], "trace": steps})
        print(f"{args.task}, BC on {name} ({int(keep.sum())} transitions, {100 * random[keep].mean():.0f}% random "
              f"actions): final success {result['score']:.0f}%, periodic "
              f"{[round(e['score']) for e in result['evaluations']]}")
    if args.out:
        write_json(args.out, {"task": args.task, "dataset": str(path), "successful_episodes": int(succeeded.sum()),
                              "episodes": int(succeeded.size), "rows": rows})


if __name__ == "__main__":
    main()
