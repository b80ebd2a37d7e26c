"""Where does a learned reward pay on a MetaWorld dataset, and what does the policy trained on it do?

A MetaWorld dataset of the project's recipe (`data.build_metaworld`) holds scripted episodes whose actions are
replaced by random ones with probability epsilon (graded from 0 to 0.95) and fully random episodes (epsilon 1).
This script splits each relabeled file's steps by phase:
- `approach`: a successful episode's steps before its first success (reaching the object and moving it);
- `success`: a successful episode's steps from its first success on;
- `random`: the fully random episodes that never succeed (one that does counts as approach and success);
- `noisy fail`: the scripted episodes with epsilon below 1 that never succeed.
It prints two tables, each phase's mean z-scored against all kept steps (an episode's first `--skip` steps are left
out, where the start windows of `last` and `window` carry offsets of their own), beside the true reward's: the
per-step reward, and the discounted reward to go (`--gamma`, IQL's 0.99 by default; summed to the episode's end,
so steps late in an episode, most of the success phase, have less of the future to collect). The first says
which steps a reward pays, the second which states it values once what follows is counted.

`--rollout CELL` (a pipeline cell folder with a finished `policy/`) rolls the cell's policy out for `--episodes`
episodes through `rl.evaluate.evaluate_in_env` and prints, per episode, success, the end effector's start and final
position, how far the object is from its target (`obj_to_target`) at the first and last step, and the mean
absolute action over the last 100 steps (near 0: the policy stands still).

    .venv/bin/python benchmarks/metaworld_reward_phases.py docs/results/readout-cpu/cells/window-close--*/relabeled.hdf5
    .venv/bin/python benchmarks/metaworld_reward_phases.py \\
        --rollout docs/results/readout-cpu/cells/window-close--mr--s0--e3428e91f2
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from prefmoe.atomic import read_json
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.locate import load_dataset
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import get_task
from prefmoe.rl.evaluate import evaluate_in_env
from prefmoe.rl.policy_run import load_policy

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


def reward_to_go(rewards: np.ndarray, data: OfflineDataset, gamma: float) -> np.ndarray:
    """(N,) sum over k >= 0 of gamma**k r[t + k], up to the end of t's episode."""
    out = np.empty(len(rewards), dtype=np.float64)
    for start, length in zip(data.episode_starts, data.episode_lengths, strict=True):
        acc = 0.0
        for t in range(start + length - 1, start - 1, -1):
            acc = float(rewards[t]) + gamma * acc
            out[t] = acc
    return out


def phase_means(values: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, float]:
    """Each phase's mean value, z-scored against the steps of every phase together (nan for an empty phase)."""
    kept = np.any(np.stack(list(masks.values())), axis=0)
    mu, sd = float(values[kept].mean()), float(values[kept].std())
    if sd == 0.0:
        raise SystemExit("the values are constant over the kept steps; no phase can be told from another")
    return {name: float((values[m].mean() - mu) / sd) if m.any() else float("nan") for name, m in masks.items()}


class StepRecorder(gym.Wrapper):
    """Keeps each episode's first observation and every step's observation, action and info."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.episodes: list[dict[str, Any]] = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.episodes.append({"start": obs, "obs": [], "actions": [], "infos": []})
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        episode = self.episodes[-1]
        episode["obs"].append(obs)
        episode["actions"].append(np.asarray(action))
        episode["infos"].append(info)
        return obs, reward, terminated, truncated, info


def rollout_rows(policy: Any, task_name: str, episodes: int, seed: int) -> list[str]:
    """One table row per episode of `policy` (anything with SB3's `predict`) on a MetaWorld task."""
    task = get_task(task_name)
    env = StepRecorder(make_env(task, seed=seed))
    try:
        result = evaluate_in_env(policy, env, episodes, seed=seed, max_steps=task.horizon)
    finally:
        env.close()
    rows = []
    for ep, (success, record) in enumerate(zip(result.successes, env.episodes, strict=True)):
        dist = [float(info.get("obj_to_target", np.nan)) for info in record["infos"]]
        size = float(np.abs(np.stack(record["actions"][-100:])).mean())
        rows.append(f"| {ep} | {'yes' if success else 'no'} | {np.round(record['start'][:3], 2).tolist()} | "
                    f"{np.round(record['obs'][-1][:3], 2).tolist()} | {dist[0]:.3f} -> {dist[-1]:.3f} | {size:.3f} |")
    return rows


def _phase_tables(paths: list[Path], skip: int, gamma: float) -> None:
    rows: dict[str, list[str]] = {"per-step reward": [], f"discounted reward to go (gamma {gamma:g})": []}
    fingerprint = None
    for i, path in enumerate(paths):
        data = load_dataset(path)
        relabel = data.metadata.get("relabel", {})
        if i == 0:
            fingerprint = relabel.get("dataset_fingerprint")
        elif relabel.get("dataset_fingerprint") != fingerprint:
            raise SystemExit(f"{path}: not a relabel of the dataset {paths[0]} relabels (its fingerprint differs)")
        if i == 0:  # every file relabels the same dataset (checked above), so the phases are the first file's
            masks = phase_masks(data, skip)
        series = [("true reward", "-", data.infos["true_reward"])] if i == 0 and "true_reward" in data.infos else []
        series.append((path.parent.name, relabel.get("readout", "markovian"), data.rewards))
        for name, readout, rewards in series:
            values = np.asarray(rewards, np.float64)
            for table, v in zip(rows, (values, reward_to_go(values, data, gamma)), strict=True):
                means = phase_means(v, masks)
                rows[table].append(f"| {name} | {readout} | " + " | ".join(f"{means[p]:+.2f}" for p in PHASES) + " |")
    for table, lines in rows.items():
        print(f"\n{table}, phase means z-scored over the kept steps")
        print("| file | readout | " + " | ".join(PHASES) + " |")
        print("|---" * (len(PHASES) + 2) + "|")
        print("\n".join(lines))
    print(f"(steps per phase: {', '.join(f'{p} {int(m.sum())}' for p, m in masks.items())})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, help="relabeled HDF5 files of one MetaWorld dataset")
    parser.add_argument("--skip", type=int, default=10, help="steps left out at each episode start")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount of the reward to go (IQL's)")
    parser.add_argument("--rollout", action="append", default=[], type=Path, metavar="CELL",
                        help="a pipeline cell folder whose policy to roll out")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=777, help="first reset seed of the rollouts")
    args = parser.parse_args()
    if not args.files and not args.rollout:
        parser.error("give relabeled files, --rollout CELL, or both")
    torch.set_num_threads(1)
    if args.files:
        _phase_tables(args.files, args.skip, args.gamma)
    for cell in args.rollout:
        actor, _ = load_policy(cell / "policy")
        actor.eval()
        print(f"\n{cell.name}: {args.episodes} episodes of the final policy")
        print("| episode | success | hand at start | hand at end | obj_to_target first -> last | mean abs action, "
              "last 100 steps |")
        print("|---|---|---|---|---|---|")
        print("\n".join(rollout_rows(actor, read_json(cell / "config.json")["task"], args.episodes, args.seed)))


if __name__ == "__main__":
    main()
