"""Where do AntMaze policies end up? Roll out a trained policy run from the evaluation start and say how it fails.

For each episode (the evaluation task: start (1, 1), fixed goal cell, `--steps` steps, default the task's
horizon) it reports the cells left to the goal at the end (BFS through free cells; 0 in the goal cell), the fewest
cells left at any step, the first step at which the ant lay on its back (torso up-axis pointing down), the path
walked (m) and whether it reached the goal. The episode ends at the goal, as the evaluation does. Prints one line
per episode and a summary; with `--out`, writes the rows as JSON.

    .venv/bin/python benchmarks/antmaze_policy_check.py antmaze-medium-play R/medium-oracle/policy --episodes 20
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from prefmoe.atomic import write_json
from prefmoe.data.antmaze_controller import torso_up
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import get_task
from prefmoe.rl.policy_run import load_policy


def rollouts(task_name: str, run: Path, episodes: int, steps: int | None, seed: int) -> list[dict]:
    task = get_task(task_name)
    actor, _ = load_policy(run)
    actor.eval()
    env = make_env(task, seed=seed).env  # without the TimeLimit: `steps` may exceed the horizon
    maze = env.unwrapped.maze

    def left(xy: np.ndarray) -> int:
        return maze.cells_between(maze.free_cell_of(xy), maze.goal_cell)

    rows = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        best, path, flipped, success = left(obs[:2]), 0.0, None, False
        for t in range(steps or task.horizon):
            with torch.no_grad():
                action = actor.act(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
            nxt, _, terminated, _, info = env.step(np.clip(action, -1.0, 1.0))
            path += float(np.linalg.norm(nxt[:2] - obs[:2]))
            obs = nxt
            best = min(best, left(obs[:2]))
            if flipped is None and torso_up(obs) < 0.0:
                flipped = t
            success = success or bool(info.get("success"))
            if terminated:
                break
        rows.append({"episode": ep, "cells_left": left(obs[:2]), "best_cells_left": best, "flipped_at": flipped,
                     "path_m": round(path, 1), "success": success})
    env.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("run", type=Path, help="a policy run directory (`prefmoe run ... --out R`: R/policy)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int, default=None, help="steps per episode (default: the task's horizon)")
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = rollouts(args.task, args.run, args.episodes, args.steps, args.seed)
    for r in rows:
        print(f"  episode {r['episode']}: {r['cells_left']} cells left (best {r['best_cells_left']}), on its back "
              f"from step {r['flipped_at']}, walked {r['path_m']} m, success {r['success']}")
    flips = sum(r["flipped_at"] is not None for r in rows)
    print(f"{args.run}: {sum(r['success'] for r in rows)} of {len(rows)} reached the goal; {flips} ended on the "
          f"ant's back; median cells left {np.median([r['cells_left'] for r in rows]):.0f}")
    if args.out is not None:
        write_json(args.out, {"task": args.task, "run": str(args.run), "rows": rows})


if __name__ == "__main__":
    main()
