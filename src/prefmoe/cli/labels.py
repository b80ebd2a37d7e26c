"""`prefmoe labels`: preference pools: import, inspect, export, corrupt (and `simulate`, in labels_simulate.py)."""

from __future__ import annotations

import argparse

from prefmoe.atomic import json_text
from prefmoe.cli.dataset_arg import DATASET_HELP, open_dataset
from prefmoe.prefs.corruption import flip_labels
from prefmoe.prefs.csv_io import export_csv, import_csv
from prefmoe.prefs.pool import PreferencePool
from prefmoe.prefs.stats import format_stats, pool_stats
from prefmoe.prefs.unirlhf import ON_CROSSING, import_unirlhf


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("labels", help="preference pools: simulate, import, inspect, export, corrupt",
                            description="Preference pools: simulate, import (Uni-RLHF, CSV), inspect, export, corrupt.")
    labels_sub = parser.add_subparsers(dest="labels_command", metavar="COMMAND")
    parser.set_defaults(func=lambda args: parser.print_help())

    p = labels_sub.add_parser("import-unirlhf", help="import Uni-RLHF crowd (and scripted-teacher) label files")
    p.add_argument("folder", help="folder with indices_1_*.pkl, indices_2_*.pkl and *_label_*.pkl files")
    p.add_argument("--dataset", required=True, help=DATASET_HELP)
    p.add_argument("--out", required=True, help="pool file to write")
    p.add_argument("--segment-len", type=int, default=None, help="segment length (default: len_<L> in the name)")
    p.add_argument("--teacher", default=None, help="another folder holding the scripted-teacher label set")
    p.add_argument("--match", default=None, help="use only label sets whose file names contain this text")
    p.add_argument("--on-crossing", choices=ON_CROSSING, default="drop",
                   help="pairs whose segment crosses an episode end: drop them (default) or fail")
    p.add_argument("--allow-env-mismatch", action="store_true",
                   help="import even when the file or folder name names another environment than the dataset's")
    p.set_defaults(func=_import_unirlhf)

    p = labels_sub.add_parser("info", help="statistics of a pool")
    p.add_argument("pool", help="pool file")
    p.add_argument("--dataset", default=None, help=f"also check the pool against this {DATASET_HELP}")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")
    p.set_defaults(func=_info)

    p = labels_sub.add_parser("export-csv", help="write a pool as CSV (one row per label)")
    p.add_argument("pool", help="pool file")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.set_defaults(func=_export_csv)

    p = labels_sub.add_parser("import-csv", help="read hand-made labels from CSV into a pool")
    p.add_argument("csv", help="CSV file (columns start0, start1, label; optional segment_len, annotator, ...)")
    p.add_argument("--dataset", required=True, help=DATASET_HELP)
    p.add_argument("--out", required=True, help="pool file to write")
    p.add_argument("--segment-len", type=int, default=None, help="segment length when the CSV has no column")
    p.set_defaults(func=_import_csv)

    p = labels_sub.add_parser("flip", help="flip a fraction of the non-tie labels (seeded corruption)")
    p.add_argument("pool", help="pool file")
    p.add_argument("--rate", type=float, required=True, help="fraction of non-tie labels to flip, in [0, 1]")
    p.add_argument("--seed", type=int, default=0, help="which labels flip depends only on the pool and this")
    p.add_argument("--out", required=True, help="pool file to write")
    p.set_defaults(func=_flip)

    from prefmoe.cli import labels_simulate

    labels_simulate.register(labels_sub)


def _import_unirlhf(args: argparse.Namespace) -> int:
    dataset = open_dataset(args.dataset)
    pool = import_unirlhf(args.folder, dataset, segment_len=args.segment_len, teacher_dir=args.teacher,
                          match=args.match, on_crossing=args.on_crossing, check_env=not args.allow_env_mismatch)
    pool.save(args.out)
    prov = pool.metadata["provenance"]
    gt = "with" if pool.has_ground_truth else "without"
    print(f"wrote {args.out}: {pool.n_labels} labels, segment length {pool.segment_len}, {gt} scripted-teacher "
          f"labels ({prov['n_dropped_crossing']} of {prov['n_in_file']} pairs dropped: they cross an episode end)")
    return 0


def _info(args: argparse.Namespace) -> int:
    dataset = open_dataset(args.dataset) if args.dataset else None
    stats = pool_stats(PreferencePool.load(args.pool, dataset))
    if args.json:
        print(json_text(stats), end="")
    else:
        print(format_stats(stats))
    return 0


def _export_csv(args: argparse.Namespace) -> int:
    pool = PreferencePool.load(args.pool)
    export_csv(pool, args.out)
    print(f"wrote {args.out}: {pool.n_labels} rows")
    return 0


def _import_csv(args: argparse.Namespace) -> int:
    pool = import_csv(args.csv, open_dataset(args.dataset), segment_len=args.segment_len)
    pool.save(args.out)
    print(f"wrote {args.out}: {pool.n_labels} labels, {pool.n_pairs} pairs, segment length {pool.segment_len}")
    return 0


def _flip(args: argparse.Namespace) -> int:
    pool = flip_labels(PreferencePool.load(args.pool), args.rate, args.seed)
    pool.save(args.out)
    n = pool.metadata["corruption"][-1]["n_flipped"]
    print(f"wrote {args.out}: flipped {n} of {int(pool.non_tie_mask().sum())} non-tie labels (seed {args.seed})")
    return 0
