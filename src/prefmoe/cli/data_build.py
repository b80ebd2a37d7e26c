"""`prefmoe data build TASK`: build a task's offline dataset locally, deterministically under a seed."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD, get_task
from prefmoe.errors import PrefMoEError

_METAWORLD_OPTIONS = ("episodes", "eps_max", "eps_min", "random_fraction", "action_noise_std")
_LOCOMOTION_OPTIONS = ("total_steps", "random_steps", "eval_every", "eval_episodes", "hidden", "rollout_steps",
                       "medium_threshold", "work_dir")
_ANTMAZE_OPTIONS = ("preset", "controller_steps", "transitions", "action_noise", "hidden", "work_dir")
_OPTIONS = {METAWORLD: _METAWORLD_OPTIONS, LOCOMOTION: _LOCOMOTION_OPTIONS, ANTMAZE: _ANTMAZE_OPTIONS}


def register(sub: argparse._SubParsersAction) -> None:
    """Add this command to its group's subparsers."""
    p = sub.add_parser(
        "build", help="build a task's dataset (MetaWorld scripted policies, or the D4RL recipe with SAC)",
        description="Build a task's offline dataset in D4RL's HDF5 layout. The same command and seed give the same "
                    "arrays. Locomotion and AntMaze builds train SAC in checkpointed chunks: rerun a killed build to "
                    "resume.",
    )
    p.add_argument("task", help="task name (`prefmoe tasks` lists them)")
    p.add_argument("--out", type=Path, help="output .hdf5 (default: the user cache, $PREFMOE_CACHE or "
                                            "~/.cache/prefmoe, keyed by task, recipe and seed)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything random in the build (default 0)")
    p.add_argument("--force", action="store_true", help="rebuild even if the cached file exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when stderr is "
                                                              "not a terminal)")
    mw = p.add_argument_group("MetaWorld size options")
    mw.add_argument("--episodes", type=int, help="episodes of 500 steps (default 100)")
    mw.add_argument("--eps-max", type=float, help="random-action probability of the noisiest episode (0.95)")
    mw.add_argument("--eps-min", type=float, help="random-action probability of the cleanest episode (0)")
    mw.add_argument("--random-fraction", type=float, help="share of fully random episodes (0; drawer-close 0.3)")
    mw.add_argument("--action-noise-std", type=float, help="Gaussian action noise std (0.1)")
    lo = p.add_argument_group("locomotion size options")
    lo.add_argument("--total-steps", type=int, help="SAC environment steps of the whole run (400000)")
    lo.add_argument("--random-steps", type=int, help="uniform random steps before learning (5000)")
    lo.add_argument("--eval-every", type=int, help="steps per chunk: evaluation, snapshot, checkpoint (10000)")
    lo.add_argument("--eval-episodes", type=int, help="episodes per evaluation (3)")
    lo.add_argument("--hidden", help="hidden sizes of SAC's networks, e.g. 64,64 (default SB3's 256,256)")
    lo.add_argument("--rollout-steps", type=int, help="transitions per policy rollout dataset (100000)")
    lo.add_argument("--medium-threshold", type=float, help="evaluated return of the medium snapshot "
                                                           "(hopper 1400, halfcheetah 4500, walker2d 1850)")
    lo.add_argument("--work-dir", type=Path, help="training work folder (default: next to the output, shared by "
                                                  "the robot's variants; AntMaze: the folder of its work folders)")
    lo.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                    help="continue the training run found in the work folder (default) or start it afresh")
    lo.add_argument("--threads", type=int, default=1, help="torch threads during the build (default 1)")
    am = p.add_argument_group("AntMaze options (also --hidden, --work-dir, --resume, --threads)")
    am.add_argument("--preset", choices=("smoke", "cpu", "paper"),
                    help="budget: smoke (minutes), cpu (460k controller steps, 200k transitions; default), paper "
                         "(1M, 1M)")
    am.add_argument("--controller-steps", type=int,
                    help="SAC steps of the goal-reaching controller (more than a finished run extends it)")
    am.add_argument("--transitions", type=int, help="transitions of play data (a multiple of 1000)")
    am.add_argument("--action-noise", type=float, help="Gaussian noise std on the controller's actions (0.2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    spec = get_task(args.task)
    if spec.builder is None:
        raise PrefMoEError(f"task {spec.name}: {spec.builder_note or 'no dataset builder'}")
    given = {k for names in _OPTIONS.values() for k in names if getattr(args, k) is not None}
    foreign = given - set(_OPTIONS.get(spec.domain, ()))
    if foreign:
        names = ", ".join(sorted("--" + k.replace("_", "-") for k in foreign))
        raise PrefMoEError(f"task {spec.name}: {names} do not apply to {spec.domain} builds")
    if args.threads < 1:
        raise PrefMoEError(f"--threads must be at least 1, got {args.threads}")
    progress = not args.no_progress
    if spec.domain == METAWORLD:
        from prefmoe.data.build_metaworld import build_metaworld, default_config

        config: Any = default_config(spec.name, **{k: getattr(args, k) for k in _METAWORLD_OPTIONS})
        out = _output(args, spec.name, config.recipe_id())
        if out is None:
            return 0
        build_metaworld(spec.name, out, config, seed=args.seed, progress=progress)
    elif spec.domain == LOCOMOTION:
        from prefmoe.data.build_locomotion import LocomotionBuildConfig, build_locomotion
        from prefmoe.data.sac_snapshots import SACTrainConfig

        train = {k: getattr(args, k) for k in ("total_steps", "random_steps", "eval_every", "eval_episodes")
                 if getattr(args, k) is not None}
        if args.hidden is not None:
            train["net_arch"] = _hidden(args.hidden)
        build = {k: getattr(args, k) for k in ("rollout_steps", "medium_threshold") if getattr(args, k) is not None}
        config = LocomotionBuildConfig(train=SACTrainConfig(**train), **build)
        out = _output(args, spec.name, config.recipe_id())
        if out is None:
            return 0
        build_locomotion(spec.name, out, config, seed=args.seed, work_dir=args.work_dir, resume=args.resume,
                         threads=args.threads, progress=progress)
    elif spec.domain == ANTMAZE:
        from prefmoe.data.build_antmaze import build_antmaze, preset_config

        config = preset_config(args.preset or "cpu", controller_steps=args.controller_steps,
                               transitions=args.transitions, action_noise=args.action_noise,
                               net_arch=_hidden(args.hidden) if args.hidden is not None else None)
        out = _output(args, spec.name, config.recipe_id())
        if out is None:
            return 0
        build_antmaze(spec.name, out, config, seed=args.seed, work_dir=args.work_dir, resume=args.resume,
                      threads=args.threads, progress=progress)
    else:
        raise PrefMoEError(f"task {spec.name}: no builder for domain {spec.domain}")
    _summary(out)
    return 0


def _output(args: argparse.Namespace, task: str, recipe_id: str) -> Path | None:
    """The output path; None when the cached file already exists (and --force is not given)."""
    if args.out is not None:
        if args.out.exists() and args.out.is_dir():
            raise PrefMoEError(f"{args.out}: is a folder, expected an .hdf5 file path")
        return args.out
    from prefmoe.data.locate import DataLocator, cache_path

    out = cache_path(DataLocator.from_env(os.environ).cache_dir, task, recipe_id, args.seed)
    if out.exists() and not args.force:
        print(f"{out}: already built (use --force to rebuild)")
        return None
    return out


def _hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise PrefMoEError(f"--hidden {text!r}: expected comma-separated positive sizes such as 64,64")
    return sizes


# Below this mean speed (m/s) towards the waypoints an AntMaze build says its controller failed.
SLOW_WAYPOINT_SPEED = 0.2


def _summary(out: Path) -> None:
    from prefmoe.data.hdf5 import load_hdf5

    ds = load_hdf5(out)
    line = f"wrote {out}: {ds.n_transitions} transitions, {ds.n_episodes} episodes"
    if "success" in ds.infos:
        n_success = sum(bool(ds.infos["success"][ds.episode_slice(i)].max() > 0) for i in range(ds.n_episodes))
        line += f" ({n_success} with a success)"
    print(line)
    speed = ds.metadata.get("waypoint_speed")
    if speed is not None and speed < SLOW_WAYPOINT_SPEED:
        print(f"warning: {out}: the ant closed on its waypoints at only {speed:.2f} m/s (a walking controller makes "
              f"about 1): its controller did not learn to walk to a target, so the data is an ant moving about in "
              f"place; see controller_evals in `prefmoe data info`")
