"""`prefmoe data build TASK`: build a task's offline dataset locally, deterministically under a seed."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from prefmoe.cli.config_flags import add_config_flags, flag_values
from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD, get_task
from prefmoe.errors import PrefMoEError


def register(sub: argparse._SubParsersAction) -> None:
    """Add this command to its group's subparsers (its flags come from the builders' configs, added when used)."""
    p = sub.add_parser(
        "build", help="build a task's dataset (MetaWorld scripted policies, or the D4RL recipe with SAC)",
        description="Build a task's offline dataset in D4RL's HDF5 layout. The same command and seed give the same "
                    "arrays. Locomotion and AntMaze builds train SAC in checkpointed chunks: rerun a killed build to "
                    "resume. Each size option sets that field of the domain's build config; unset, the preset's "
                    "value is kept.",
        populate=_add_arguments,
    )
    p.set_defaults(func=run)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    from prefmoe.data.build_antmaze import PRESETS, AntMazeBuildConfig
    from prefmoe.data.build_locomotion import LocomotionBuildConfig
    from prefmoe.data.build_metaworld import MetaWorldBuildConfig
    from prefmoe.data.sac_snapshots import SACTrainConfig

    p.add_argument("task", help="task name (`prefmoe tasks` lists them)")
    p.add_argument("--out", type=Path, help="output .hdf5 (default: the user cache, $PREFMOE_CACHE or "
                                            "~/.cache/prefmoe, keyed by task, recipe and seed)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything random in the build (default 0)")
    p.add_argument("--force", action="store_true", help="rebuild even if the cached file exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when stderr is "
                                                              "not a terminal)")
    add_config_flags(p.add_argument_group("MetaWorld size options (MetaWorldBuildConfig)"), MetaWorldBuildConfig)
    lo = p.add_argument_group("locomotion size options (SACTrainConfig, LocomotionBuildConfig)")
    add_config_flags(lo, SACTrainConfig, rename={"net_arch": "hidden"}, metavar={"net_arch": "N,N"})
    add_config_flags(lo, LocomotionBuildConfig)
    lo.add_argument("--work-dir", type=Path, help="training work folder (default: next to the output, shared by "
                                                  "the robot's variants; AntMaze: the folder of its work folders)")
    lo.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                    help="continue the training run found in the work folder (default) or start it afresh")
    lo.add_argument("--threads", type=int, default=1, help="torch threads during the build (default 1)")
    am = p.add_argument_group("AntMaze options (AntMazeBuildConfig; also --hidden, --work-dir, --resume, --threads)")
    am.add_argument("--preset", choices=tuple(PRESETS),
                    help="budget: smoke (minutes), cpu (460k controller steps, 200k transitions; default), paper "
                         "(1M, 1M)")
    am.add_argument("--controller-steps", type=int, metavar="N",
                    help="SAC steps of the goal-reaching controller, its run's total_steps (more than a finished run "
                         "extends it)")
    add_config_flags(am, AntMazeBuildConfig)


def _domain_options(args: argparse.Namespace) -> dict[str, set[str]]:
    """The flags (dests) that apply to each domain's build."""
    by_config: dict[str, set[str]] = {}
    for flag in args.config_flags.values():
        by_config.setdefault(flag.config.__name__, set()).add(flag.dest)
    return {METAWORLD: by_config["MetaWorldBuildConfig"],
            LOCOMOTION: by_config["SACTrainConfig"] | by_config["LocomotionBuildConfig"] | {"work_dir"},
            ANTMAZE: by_config["AntMazeBuildConfig"] | {"preset", "controller_steps", "net_arch", "work_dir"}}


def run(args: argparse.Namespace) -> int:
    spec = get_task(args.task)
    if spec.builder is None:
        raise PrefMoEError(f"task {spec.name}: {spec.builder_note or 'no dataset builder'}")
    options = _domain_options(args)
    flags = {flag.dest: flag.flag for flag in args.config_flags.values()}
    given = {k for names in options.values() for k in names if getattr(args, k) is not None}
    foreign = given - options.get(spec.domain, set())
    if foreign:
        names = ", ".join(sorted(flags.get(k, "--" + k.replace("_", "-")) for k in foreign))
        raise PrefMoEError(f"task {spec.name}: {names} do not apply to {spec.domain} builds")
    if args.threads < 1:
        raise PrefMoEError(f"--threads must be at least 1, got {args.threads}")
    progress = not args.no_progress
    if spec.domain == METAWORLD:
        from prefmoe.data.build_metaworld import MetaWorldBuildConfig, build_metaworld, default_config

        config: Any = default_config(spec.name, **flag_values(args, MetaWorldBuildConfig))
        out = _output(args, spec.name, config.recipe_id())
        if out is None:
            return 0
        build_metaworld(spec.name, out, config, seed=args.seed, progress=progress)
    elif spec.domain == LOCOMOTION:
        from prefmoe.data.build_locomotion import LocomotionBuildConfig, build_locomotion
        from prefmoe.data.sac_snapshots import SACTrainConfig

        config = LocomotionBuildConfig(train=SACTrainConfig(**flag_values(args, SACTrainConfig)),
                                       **flag_values(args, LocomotionBuildConfig))
        out = _output(args, spec.name, config.recipe_id())
        if out is None:
            return 0
        build_locomotion(spec.name, out, config, seed=args.seed, work_dir=args.work_dir, resume=args.resume,
                         threads=args.threads, progress=progress)
    elif spec.domain == ANTMAZE:
        from prefmoe.data.build_antmaze import AntMazeBuildConfig, build_antmaze, preset_config
        from prefmoe.data.sac_snapshots import SACTrainConfig

        config = preset_config(args.preset or "cpu", controller_steps=args.controller_steps,
                               net_arch=flag_values(args, SACTrainConfig).get("net_arch"),
                               **flag_values(args, AntMazeBuildConfig))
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
