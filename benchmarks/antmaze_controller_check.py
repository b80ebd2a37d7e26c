"""Does the AntMaze controller walk to its targets? Probe every snapshot of a controller run in open space.

For each saved snapshot of the SAC controller (`prefmoe data build antmaze-*` trains it in checkpointed chunks),
runs a few deterministic episodes of the controller's own training task (a target within `target_radius`, a new
one once reached) and reports: targets reached, the mean speed (m/s) at which the torso closed on its target, and
how many episodes ended early (torso height outside Ant-v5's range, or on its back where the task has
`end_when_flipped`; an ant on its back is otherwise healthy, and the maze table counts those). A controller that
walks makes about 1 m/s; the first cpu preset run (Ant-v5's reward weights, world-frame target) made 0.03-0.07
m/s at the snapshots probed (100k, 260k and 280k steps), which is how its failure was found.
With `--maze`, it also drives the snapshot the build picks (or `--chunk K`) through each maze as the data's
navigation policy, from the evaluation start to the evaluation goal, the SAC policy's mean action with the data's
Gaussian action noise and without (the data also samples SAC's own stochastic action):
the fraction of episodes that reach the goal within the evaluation's 1000 steps and the median steps they took.
The behaviour policy's own success says how often its data shows the whole way from start to goal.
Writes OUT (JSON) and prints Markdown tables. Run it beside a build: it only reads the work folder.

    .venv/bin/python benchmarks/antmaze_controller_check.py --preset cpu --episodes 3 --maze 10 \\
        --out benchmarks/results/antmaze_controller_cpu.json
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch

from prefmoe.atomic import write_json
from prefmoe.checkpoint import load_checkpoint
from prefmoe.data.antmaze_controller import TargetReachAnt, WaypointController, controller_work_dir, torso_up
from prefmoe.data.build_antmaze import preset_config
from prefmoe.data.locate import DataLocator
from prefmoe.data.sac_snapshots import TrainingRun, make_sac
from prefmoe.envs.antmaze import D4RLAntMaze, get_maze


def probe(preset: str, seed: int, episodes: int, steps: int, work_root: Path) -> list[dict]:
    config = preset_config(preset)
    work_dir = controller_work_dir(work_root, config.controller, config.train, seed)
    snapshots = sorted(work_dir.glob("snapshot-*.json"))
    if not snapshots:
        raise SystemExit(f"{work_dir}: no controller snapshot yet (start `prefmoe data build` first)")
    run = TrainingRun(config=config.train, work_dir=work_dir)
    env = TargetReachAnt(config.controller)
    model = make_sac(config.controller.make_env(), config.train, seed)
    rows = []
    for snap in snapshots:
        chunk = int(snap.stem.split("-")[1])
        model.policy.actor.load_state_dict(run.snapshot_actor(chunk))
        reached = unhealthy = 0
        progress: list[float] = []
        for episode in range(episodes):
            obs, _ = env.reset(seed=10_000 + episode)
            for _ in range(steps):
                before = float(np.linalg.norm(obs[-2:]))
                action, _ = model.predict(obs, deterministic=True)
                obs, _, terminated, _, info = env.step(action)
                if info["reached"]:
                    reached += 1  # a new target is drawn: this step's distance change is not progress
                else:
                    progress.append(before - float(np.linalg.norm(obs[-2:])))
                if terminated:
                    unhealthy += 1
                    break
        rows.append({"chunk": chunk, "env_steps": (chunk + 1) * config.train.eval_every, "targets_reached": reached,
                     "speed_to_target": float(np.mean(progress)) / env.dt, "unhealthy_ends": unhealthy,
                     "episodes": episodes, "steps": steps})
    env.close()
    return rows


def navigate(preset: str, seed: int, episodes: int, steps: int, work_root: Path, chunk: int | None = None,
             target_distance: float | None = None) -> list[dict]:
    """The build's controller (best snapshot, or snapshot `chunk`) from the evaluation start to the evaluation goal
    in each maze."""
    config = preset_config(preset)
    run = TrainingRun(config=config.train, work_dir=controller_work_dir(work_root, config.controller, config.train,
                                                                        seed))
    run.evals = [(int(s), float(r)) for s, r in load_checkpoint(run.work_dir / "state")[0]["evals"]]
    if chunk is not None:
        run.evals = run.evals[:chunk + 1]
    # the snapshot is chosen once (the choice does not depend on the maze), then steered through each maze
    chosen, used, _ = WaypointController.from_run(run, config.controller, get_maze("medium"), seed,
                                                  0 if chunk is not None else config.selection_episodes)
    if chunk is not None:
        chosen.model.policy.actor.load_state_dict(run.snapshot_actor(chunk))
        used = chunk
    rows = []
    for name in ("medium", "large"):
        maze = get_maze(name)
        controller = WaypointController(chosen.model, maze, config.controller.target_frame, target_distance)
        env = D4RLAntMaze(maze)
        for noise in (0.0, config.action_noise):
            rng = np.random.default_rng(seed)
            taken, left, flipped = [], [], 0
            for episode in range(episodes):
                obs, _ = env.reset(seed=20_000 + episode)
                for t in range(1, steps + 1):
                    action, _ = controller.act(obs, env.goal, deterministic=True)
                    action = np.clip(action + noise * rng.standard_normal(action.shape), -1.0, 1.0)
                    obs, _, terminated, _, _ = env.step(action)
                    if terminated:
                        taken.append(t)
                        break
                else:
                    left.append(maze.cells_between(maze.free_cell_of(obs[:2]), maze.goal_cell))
                    flipped += torso_up(obs) < 0.0
            rows.append({"maze": name, "chunk": used, "action_noise": noise, "episodes": episodes,
                         "success": len(taken) / episodes,
                         "median_steps": float(np.median(taken)) if taken else None,
                         "failed_cells_left": left, "failed_upside_down": flipped})
        env.close()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--steps", type=int, default=500, help="steps per probe episode (the training time limit)")
    p.add_argument("--maze", type=int, default=0, metavar="N",
                   help="also run N navigation episodes per maze and noise level with the best snapshot")
    p.add_argument("--chunk", type=int, default=None, help="navigate with this snapshot, not the build's choice")
    p.add_argument("--target-distance", type=float, default=None,
                   help="show the controller the waypoint's direction at this distance (D4RL: 10)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--work-root", default=None, help="folder holding the controller work folder (default: the cache)")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    root = Path(args.work_root) if args.work_root else DataLocator.from_env(os.environ).datasets_dir
    rows = probe(args.preset, args.seed, args.episodes, args.steps, root)
    print("| chunk | env steps | targets reached | speed to target (m/s) | unhealthy ends |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['chunk']} | {r['env_steps']:,} | {r['targets_reached']} in {r['episodes']} x {r['steps']} | "
              f"{r['speed_to_target']:.2f} | {r['unhealthy_ends']} |")
    nav = navigate(args.preset, args.seed, args.maze, 1000, root, args.chunk,
                                args.target_distance) if args.maze else []
    if nav:
        print("\n| maze | snapshot | action noise | reached the goal in 1000 steps | median steps | failures: cells "
              "left, upside down |")
        print("|---|---|---|---|---|---|")
        for r in nav:
            steps = "-" if r["median_steps"] is None else f"{r['median_steps']:.0f}"
            print(f"| {r['maze']} | {r['chunk']} | {r['action_noise']} | {r['success']:.0%} of {r['episodes']} | "
                  f"{steps} | {r['failed_cells_left']}, {r['failed_upside_down']} |")
    if args.out:
        write_json(Path(args.out), {"preset": args.preset, "seed": args.seed, "rows": rows, "navigation": nav})


if __name__ == "__main__":
    main()
