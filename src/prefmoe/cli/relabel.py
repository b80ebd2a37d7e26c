"""`prefmoe relabel`: write a copy of a dataset whose rewards are a trained reward model's."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from prefmoe.atomic import json_text
from prefmoe.cli.progress import show_bars
from prefmoe.cli.threads import THREADS_HELP, set_threads
from prefmoe.display import number
from prefmoe.errors import PrefMoEError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "relabel", help="relabel a dataset's rewards with a trained reward model (true rewards kept)",
        description="Markovian models score each transition; sequence models see causal windows of H transitions "
                    "(H = the run's segment length), read out by --readout. The true rewards go to "
                    "infos/true_reward; provenance and fidelity to the 'relabel' metadata.",
    )
    from prefmoe.relabel.relabel import READOUTS
    p.add_argument("run", metavar="RUN", help="a reward-model run directory written by `reward train`")
    p.add_argument("--dataset", required=True, metavar="PATH|TASK", help="the dataset to relabel")
    p.add_argument("--out", required=True, metavar="PATH", help="the relabeled dataset file (HDF5) to write")
    p.add_argument("--batch-size", type=int, default=256, metavar="B", help="windows per forward pass (default 256)")
    p.add_argument("--readout", default=None, choices=READOUTS,
                   help="how a sequence model's window outputs become per-step rewards: last (the output at the "
                        "window's last position), tiled (training-length windows tiling each episode), window (the "
                        "window's score over its steps), window-full (window, an episode's first steps read from "
                        "its first full window), covering (the mean over the windows covering a step); "
                        f"default: the model's own ({_readout_defaults()})")
    p.add_argument("--stride", type=int, default=1, metavar="S",
                   help="approximate, sequence models only: one window per S steps gives its last S rewards "
                        "(default 1 = exact)")
    p.add_argument("--reward", metavar="NAME",
                   help="for a model that holds several rewards, which to relabel with (prefmoe-annotator: "
                        "population, the default; majority, the expert of the largest group; or expert-K)")
    p.add_argument("--expert", type=int, metavar="K", help="relabel with expert K's reward (= --reward expert-K)")
    p.add_argument("--checkpoint", default="best", choices=("best", "last"), help="which checkpoint (default best)")
    p.add_argument("--device", default="auto", help="auto (cuda when available), cpu or cuda")
    p.add_argument("--threads", type=int, metavar="N", help=THREADS_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the relabel metadata as JSON")
    p.set_defaults(func=run_relabel)


def _readout_defaults() -> str:
    """The sequence models' default readouts in words: `window for every model`, or `window (pt: last)`: the most
    common one, then the models that differ."""
    from collections import Counter

    from prefmoe.models.registry import default_readouts

    defaults = default_readouts()
    common = Counter(defaults.values()).most_common(1)[0][0]
    others = sorted(f"{name}: {readout}" for name, readout in defaults.items() if readout != common)
    return f"{common} ({', '.join(others)})" if others else f"{common} for every model"


def _progress(total: int, quiet: bool) -> Any:
    if not show_bars(quiet):
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="relabel", unit="tr", unit_scale=True, file=sys.stderr, leave=False)


def _same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def run_relabel(args: argparse.Namespace) -> int:
    from prefmoe.checkpoint import checkpoint_digest
    from prefmoe.cli.dataset_arg import open_dataset
    from prefmoe.cli.run_arg import reward_run
    from prefmoe.data.hdf5 import save_hdf5
    from prefmoe.relabel.relabel import relabel_dataset
    from prefmoe.training.run import load_reward_model
    from prefmoe.training.run_dir import RunDir

    for flag in ("batch_size", "stride"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            raise PrefMoEError(f"--{flag.replace('_', '-')} must be at least 1, got {value}")
    set_threads(args.threads)
    args.run = reward_run(args.run)
    if Path(args.out).is_dir():
        raise PrefMoEError(f"{args.out}: is a folder, give a file name for the relabeled dataset")
    if args.expert is not None and args.reward is not None:
        raise PrefMoEError("give --reward or --expert, not both")
    weights = checkpoint_digest(RunDir(args.run).checkpoint_path(args.checkpoint))  # before loading it: what it reads
    model, config = load_reward_model(args.run, checkpoint=args.checkpoint, device=args.device)
    reward = f"expert-{args.expert}" if args.expert is not None else args.reward
    if reward is not None:
        try:
            model.choose_reward(reward)
        except PrefMoEError as exc:
            raise PrefMoEError(f"{args.run}: {exc}") from None
    dataset = open_dataset(args.dataset)
    if _same_file(dataset.source, args.out):
        raise PrefMoEError(f"{args.out}: is the input dataset; write the relabeled copy to another file")
    bar = _progress(dataset.n_transitions, args.quiet)
    t0 = time.perf_counter()
    try:
        out = relabel_dataset(model, config, dataset, run_dir=args.run, batch_size=args.batch_size,
                              stride=args.stride, progress=bar, readout=args.readout, checkpoint_sha256=weights)
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    meta = {**out.metadata["relabel"], "seconds": round(seconds, 3),
            "transitions_per_s": round(dataset.n_transitions / max(seconds, 1e-9), 1)}
    out.metadata["relabel"] = meta
    path = save_hdf5(out, args.out)
    if args.json:
        print(json_text({"out": str(path), **meta}), end="")
        return 0
    fid = meta["fidelity"]
    how = "per transition" if meta["readout"] == "markovian" else f"readout {meta['readout']}"
    if meta["stride"] > 1:
        how = f"stride {meta['stride']} (approximate)"
    which = f" ({meta['reward']} reward)" if "reward" in meta else ""
    print(f"{path}: {dataset.n_transitions} transitions in {dataset.n_episodes} episodes relabeled by "
          f"{meta['model']}{which} (window {meta['horizon']}, {how}) in {seconds:.1f} s "
          f"({meta['transitions_per_s']:.0f} transitions/s)")
    print(f"  fidelity vs true rewards: Spearman per step {number(fid['spearman_step'])}, per "
          f"{meta['horizon']}-step segment {number(fid.get('spearman_segment'))}, per episode return "
          f"{number(fid['spearman_return'])}")
    return 0
