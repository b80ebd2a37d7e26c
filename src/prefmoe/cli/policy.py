"""`prefmoe policy`: train IQL or behaviour cloning on a (relabeled) dataset, and evaluate a run."""

from __future__ import annotations

import argparse
from pathlib import Path

from prefmoe.atomic import json_text
from prefmoe.cli.config_flags import add_config_flags, flag_values
from prefmoe.cli.dataset_arg import open_dataset
from prefmoe.cli.logging_args import add_logging_arguments, wandb_run
from prefmoe.cli.progress import EpisodeProgress, resume_hint, say, show_bars
from prefmoe.cli.run_arg import policy_run
from prefmoe.cli.threads import THREADS_HELP, set_threads
from prefmoe.rl.config import PRESETS, IQLConfig, preset_config
from prefmoe.rl.policy_run import dataset_task, evaluate_run, resume_point, run_status, seed_run_dirs, train_policies


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policy", help="offline RL on a dataset: IQL or behaviour cloning, and evaluation")
    psub = p.add_subparsers(dest="policy_command", metavar="SUBCOMMAND", required=True)

    t = psub.add_parser("train", help="train (or resume) a policy run; a finished run is reported")
    t.add_argument("--dataset", required=True, help="a dataset file (HDF5, Minari folder) or a task name")
    t.add_argument("--out", required=True,
                   help="the run directory (created; an interrupted run resumes); with --seeds, their parent")
    t.add_argument("--preset", choices=list(PRESETS), default="cpu",
                   help="smoke: 500 updates; cpu: 100k, 10 episodes every 10k, 50 at the end; paper: 1M (default cpu)")
    t.add_argument("--task", help="the task, where the dataset's metadata does not name it")
    seeds = t.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                       help="several seeds trained together as one batched model, into OUT/seed0, OUT/seed1, ... "
                            "(each a normal run directory)")
    # every IQLConfig field; unset, the preset's value is kept
    add_config_flags(t.add_argument_group("IQL / BC (IQLConfig; unset: the preset's value)"), IQLConfig,
                     rename={"final_eval_episodes": "final-episodes"}, into={"seed": seeds})
    t.add_argument("--threads", type=int, metavar="N", help=THREADS_HELP)
    add_logging_arguments(t, "also log the metrics.csv rows to OUT/tensorboard")
    t.add_argument("--quiet", action="store_true", help="no progress bar and no progress lines")
    t.add_argument("--json", action="store_true", help="print the result JSON")
    t.set_defaults(func=run_train)

    e = psub.add_parser("eval", help="evaluate a finished run's policy (policy mean, fixed evaluation seeds)")
    e.add_argument("run", help="the run directory")
    e.add_argument("--episodes", type=int, help="episodes (default: the run's final-evaluation count)")
    e.add_argument("--threads", type=int, metavar="N", help=THREADS_HELP)
    e.add_argument("--quiet", action="store_true", help="no start line and no progress bar")
    e.add_argument("--json", action="store_true", help="print the evaluation JSON")
    e.set_defaults(func=run_eval)


def run_train(args: argparse.Namespace) -> int:
    set_threads(args.threads)
    given = flag_values(args, IQLConfig)
    preset_config(args.preset, **given)  # the flags are checked before the dataset loads
    dataset = open_dataset(args.dataset)
    task = dataset_task(dataset, args.task)
    configs = [preset_config(args.preset, task.name, **given)] if args.seeds is None else [
        preset_config(args.preset, task.name, **{**given, "seed": seed}) for seed in args.seeds]
    seeds = [c.seed for c in configs]
    run_dirs = [Path(args.out)] if args.seeds is None else seed_run_dirs(args.out, seeds)
    before = [run_status(d) for d in run_dirs]
    for run_dir, status in zip(run_dirs, before, strict=True):
        if status["state"] == "interrupted" and not args.quiet:
            say(f"{run_dir}: resuming at step {status['step']} of {status['steps']}")
    log = (lambda _msg: None) if args.quiet else say
    wandb_config = {**configs[0].to_dict(), "seeds": seeds, "task": task.name, "dataset": str(dataset.source)}
    with resume_hint(lambda: "; ".join(f"{d}: {resume_point(d)}" for d in run_dirs)), \
            wandb_run(args, args.out, wandb_config) as wandb:
        results = train_policies(dataset, run_dirs, configs, task, progress=show_bars(args.quiet), log=log,
                                 tensorboard=args.tensorboard, wandb=wandb)
    if args.json:
        print(json_text(results[0] if args.seeds is None else dict(zip(map(str, run_dirs), results, strict=True))),
              end="")
        return 0
    for run_dir, status, result in zip(run_dirs, before, results, strict=True):
        prefix = "already finished" if status["state"] == "finished" else "finished"
        print(f"{run_dir}: {prefix}; {result.headline()}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    set_threads(args.threads)
    args.run = policy_run(args.run)
    shown = EpisodeProgress(args.run, args.quiet)
    try:
        result = evaluate_run(args.run, args.episodes, on_start=shown.start, on_episode=shown.episode)
    finally:
        shown.close()
    if args.json:
        print(json_text(result), end="")
    else:
        print(f"{args.run}: {result.headline()}")
    return 0
