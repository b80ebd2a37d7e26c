"""Where does a learned reward pay on a MetaWorld dataset, and what does the policy trained on it do?

A MetaWorld dataset of the project's recipe (`data.build_metaworld`) holds scripted episodes whose actions are
replaced by random ones with probability epsilon (graded from 0 to 0.95) and fully random episodes (epsilon 1).
This script splits each relabeled file's per-step rewards by phase:
- `approach`: a successful episode's steps before its first success (reaching the object and moving it);
- `success`: a successful episode's steps from its first success on;
- `random`: the fully random episodes;
- `noisy fail`: the scripted episodes with epsilon below 1 that never succeed.
Each phase's mean is z-scored against all steps of the file (an episode's first `--skip` steps are left out, where
the start windows of `last` and `window` carry offsets of their own), beside the true reward's. The task rewards
the approach above random play; a learned reward that rates it below random play makes the route to success look
costly, and IQL on it has no reason to take it.

`--rollout CELL` (a pipeline cell folder with a finished `policy/`) rolls the cell's policy out for `--episodes`
episodes and prints, per episode, success, the end effector's start and final position, how far the object moved
towards its target (`obj_to_target` at the first and last step) and the mean action size over the last 100 steps
(near 0: the policy stands still).

    .venv/bin/python benchmarks/metaworld_reward_phases.py docs/results/readout-cpu/cells/window-close--*/relabeled.hdf5
    .venv/bin/python benchmarks/metaworld_reward_phases.py \\
        --rollout docs/results/readout-cpu/cells/window-close--mr--s0--e3428e91f2
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.locate import load_dataset
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import get_task
from prefmoe.rl.policy_run import load_policy
from prefmoe.run_folder import read_json

PHASES = ("approach", "success", "random", "noisy fail")


def phase_masks(data: OfflineDataset, skip: int) -> dict[str, np.ndarray]:
    """(N,) boolean mask of each phase's steps; an episode's first `skip` steps belong to none."""
    for key in ("success", "epsilon"):
        if key not in data.infos:
            raise SystemExit(f"{data.source}: no 'infos/{key}' (not a MetaWorld dataset of the project's recipe)")
    success = data.infos["success"] > 0.5
    epsilon = data.infos["epsilon"]
    masks = {name: np.zeros(len(data), dtype=bool) for name in PHASES}
    for start, length in zip(data.episode_starts, data.episode_lengths, strict=True):
        steps = np.arange(start + min(skip, length), start + length)
        hit = success[start : start + length]
        if hit.any():
            first = start + int(hit.argmax())
            masks["approach"][steps[steps < first]] = True
            masks["success"][steps[steps >= first]] = True
        elif epsilon[start] >= 1.0:
            masks["random"][steps] = True
        else:
            masks["noisy fail"][steps] = True
    return masks


def phase_means(rewards: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, float]:
    """Each phase's mean reward, z-scored against the steps of every phase together (nan for an empty phase)."""
    kept = np.any(np.stack(list(masks.values())), axis=0)
    mu, sd = float(rewards[kept].mean()), float(rewards[kept].std())
    if sd == 0.0:
        raise SystemExit("the rewards are constant over the kept steps; no phase can be told from another")
    return {name: float((rewards[m].mean() - mu) / sd) if m.any() else float("nan") for name, m in masks.items()}


def rollout_rows(cell: Path, episodes: int, seed: int) -> list[str]:
    """One line per evaluation episode of the cell's final policy (the evaluation's own seeds are not reused)."""
    actor, _ = load_policy(cell / "policy")
    actor.eval()
    task = get_task(read_json(cell / "config.json")["task"])
    env = make_env(task, seed=seed)
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MetaWorld warns about its observation-space bounds on every reset
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            start_hand, dist, sizes, success = obs[:3].copy(), [], [], False
            for _ in range(task.horizon):
                action, _ = actor.predict(obs, deterministic=True)
                action = np.clip(action, env.action_space.low, env.action_space.high)
                obs, _, terminated, truncated, info = env.step(action)
                dist.append(float(info.get("obj_to_target", np.nan)))
                sizes.append(float(np.abs(action).mean()))
                success = success or bool(info.get("success", False))
                if terminated or truncated:
                    break
            rows.append(f"| {ep} | {'yes' if success else 'no'} | {np.round(start_hand, 2).tolist()} | "
                        f"{np.round(obs[:3], 2).tolist()} | {dist[0]:.3f} -> {dist[-1]:.3f} | "
                        f"{np.mean(sizes[-100:]):.3f} |")
    env.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, help="relabeled HDF5 files of one MetaWorld dataset")
    parser.add_argument("--skip", type=int, default=10, help="steps left out at each episode start")
    parser.add_argument("--rollout", action="append", default=[], type=Path, metavar="CELL",
                        help="a pipeline cell folder whose policy to roll out")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=777, help="first reset seed of the rollouts")
    args = parser.parse_args()
    if not args.files and not args.rollout:
        parser.error("give relabeled files, --rollout CELL, or both")
    torch.set_num_threads(1)
    if args.files:
        print("| file | readout | " + " | ".join(PHASES) + " |")
        print("|---" * (len(PHASES) + 2) + "|")
        for i, path in enumerate(args.files):
            data = load_dataset(path)
            masks = phase_masks(data, args.skip)
            series = [("true reward", "-", data.infos["true_reward"])] if i == 0 and "true_reward" in data.infos else []
            readout = data.metadata.get("relabel", {}).get("readout", "markovian")
            series.append((path.parent.name, readout, data.rewards))
            for name, readout, rewards in series:
                means = phase_means(np.asarray(rewards, np.float64), masks)
                print(f"| {name} | {readout} | " + " | ".join(f"{means[p]:+.2f}" for p in PHASES) + " |")
        print(f"(steps per phase: {', '.join(f'{p} {int(m.sum())}' for p, m in masks.items())})")
    for cell in args.rollout:
        print(f"\n{cell.name}: {args.episodes} episodes of the final policy")
        print("| episode | success | hand at start | hand at end | obj_to_target first -> last | mean abs action, "
              "last 100 steps |")
        print("|---|---|---|---|---|---|")
        for row in rollout_rows(cell, args.episodes, args.seed):
            print(row)


if __name__ == "__main__":
    main()
