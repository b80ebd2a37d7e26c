"""`prefmoe reward inspect`: a PNG of one episode, learned vs true reward and PrefMoE's routing along it."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(reward_sub: argparse._SubParsersAction) -> None:
    """Add `inspect` to the `prefmoe reward` subcommands."""
    from prefmoe.relabel.relabel import READOUTS

    p = reward_sub.add_parser(
        "inspect", help="plot one episode: learned vs true per-step reward, and the routing weights (PrefMoE)")
    p.add_argument("run", metavar="RUN", help="a run directory written by `reward train`")
    p.add_argument("--dataset", required=True, metavar="PATH|TASK", help="the dataset whose episode to plot")
    p.add_argument("--episode", type=int, default=0, metavar="I", help="episode index (default 0)")
    p.add_argument("--out", metavar="PNG", help="the image to write (default RUN/inspect_episode<I>.png)")
    p.add_argument("--readout", choices=READOUTS, metavar="NAME",
                   help="how a sequence model's window outputs become per-step rewards, as in `prefmoe relabel` "
                        "(default: the model's own)")
    p.add_argument("--checkpoint", default="best", choices=("best", "last"), help="which checkpoint (default best)")
    p.add_argument("--device", default="cpu", help="auto, cpu or cuda (default cpu)")
    p.set_defaults(func=run_inspect)


def run_inspect(args: argparse.Namespace) -> int:
    from prefmoe.cli.dataset_arg import open_dataset
    from prefmoe.cli.run_arg import reward_run
    from prefmoe.relabel.inspect_plot import episode_trace, plot_episode
    from prefmoe.relabel.relabel import relabel_horizon
    from prefmoe.training.run import load_reward_model

    args.run = reward_run(args.run)
    model, config = load_reward_model(args.run, checkpoint=args.checkpoint, device=args.device)
    dataset = open_dataset(args.dataset)
    trace = episode_trace(model, dataset, args.episode, relabel_horizon(config), readout=args.readout)
    out = Path(args.out) if args.out else Path(args.run) / f"inspect_episode{args.episode}.png"
    title = f"{config.get('model', '?')} on {Path(str(dataset.source)).name}, episode {args.episode}"
    plot_episode(trace, out, title=title)
    gates = "" if trace.gates is None else f", routing weights of {trace.gates.shape[1]} experts"
    print(f"{out}: episode {args.episode} ({trace.learned.size} steps), learned ({trace.readout} readout) vs "
          f"{'true' if trace.true is not None else 'no true'} reward{gates}")
    return 0
