"""`prefmoe labels simulate`: label sampled pairs of a dataset with a simulated heterogeneous crowd."""

from __future__ import annotations

import argparse

import numpy as np

from prefmoe.cli.config_flags import add_config_flags, flag_values
from prefmoe.cli.dataset_arg import DATASET_HELP, open_dataset
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.aggregate import METHODS, aggregate
from prefmoe.prefs.corruption import flip_labels
from prefmoe.prefs.criteria import CRITERIA
from prefmoe.prefs.crowd import (
    PRESET_NOTES,
    PRESETS,
    CrowdConfig,
    crowd_config,
    disagreement_sources,
    simulate_pool,
    subsample,
)
from prefmoe.prefs.pool import TIE, PreferencePool
from prefmoe.prefs.sampling import DEFAULT_N_PAIRS, MODES


def register(sub: argparse._SubParsersAction) -> None:
    """Add this command to its group's subparsers."""
    p = sub.add_parser(
        "simulate", help="label sampled pairs with a simulated crowd (known annotator types and ground truth)",
        description="Sample pairs of segments and label them with a simulated heterogeneous crowd. The pool records "
                    "each label's annotator, query order, latent type, the task-reward teacher's label and the "
                    "probability the annotator used; its metadata says why labels disagree with the teacher.")
    p.add_argument("--dataset", required=True, help=DATASET_HELP)
    p.add_argument("--out", required=True, help="pool file to write")
    p.add_argument("--pairs", type=int, default=DEFAULT_N_PAIRS, help=f"pairs to sample (default {DEFAULT_N_PAIRS})")
    p.add_argument("--segment-len", type=int, default=50, help="segment length (default 50; the paper uses 200)")
    notes = "; ".join(f"{k}: {v}" for k, v in PRESET_NOTES.items()).replace("%", "%%")  # argparse formats %
    p.add_argument("--preset", choices=tuple(PRESETS), default="mixed", help=f"crowd preset (default mixed): {notes}")
    add_config_flags(p.add_argument_group("crowd (CrowdConfig; unset: the preset's value)"), CrowdConfig,
                     rename={"n_annotators": "annotators"})
    p.add_argument("--aggregate", choices=METHODS, default=None,
                   help="with --redundancy > 1: keep one aggregated label per pair")
    p.add_argument("--flip-rate", type=float, default=0.0,
                   help="then flip this fraction of the non-tie labels (seeded by --seed, flagged as corrupted)")
    p.add_argument("--sampling", choices=MODES, default="uniform", help="pair sampling (default uniform)")
    p.add_argument("--domain", choices=tuple(CRITERIA), default=None,
                   help="criteria domain, when the dataset's env id does not tell")
    p.set_defaults(func=run_simulate)

    p = sub.add_parser(
        "subsample", help="relabel a simulated pool's pairs by the first N annotators of its crowd",
        description="The same pairs, relabeled by the first N annotators of the crowd that made POOL (crowds nest: "
                    "the 10-annotator crowd is inside the 25, the 50, the 100). For the annotator-count ablation.")
    p.add_argument("pool", help="a pool written by `prefmoe labels simulate`")
    p.add_argument("--dataset", required=True, help=DATASET_HELP)
    p.add_argument("--annotators", type=int, required=True, help="crowd size N of the relabeled pool")
    p.add_argument("--out", required=True, help="pool file to write")
    p.set_defaults(func=run_subsample)


def run_simulate(args: argparse.Namespace) -> int:
    if args.pairs < 1:
        raise PrefMoEError(f"--pairs must be at least 1, got {args.pairs}")
    if not 0.0 <= args.flip_rate <= 1.0:
        raise PrefMoEError(f"--flip-rate must be in [0, 1], got {args.flip_rate}")
    config = crowd_config(args.preset, **flag_values(args, CrowdConfig))
    if args.aggregate and config.redundancy < 2:
        raise PrefMoEError("--aggregate needs --redundancy of at least 2 (one label per pair has nothing to merge)")
    dataset = open_dataset(args.dataset)
    pool = simulate_pool(dataset, config, args.pairs, args.segment_len, sampling=args.sampling, domain=args.domain,
                         preset=args.preset)
    if args.aggregate:
        pool = aggregate(pool, args.aggregate)
    if args.flip_rate > 0:
        pool = flip_labels(pool, args.flip_rate, config.seed)
    pool.save(args.out)
    _report(args.out, pool, config.n_annotators)
    return 0


def run_subsample(args: argparse.Namespace) -> int:
    if args.annotators < 1:
        raise PrefMoEError(f"--annotators must be at least 1, got {args.annotators}")
    dataset = open_dataset(args.dataset)
    pool = subsample(PreferencePool.load(args.pool, dataset), dataset, args.annotators)
    pool.save(args.out)
    _report(args.out, pool, args.annotators)
    return 0


def _report(out: str, pool: PreferencePool, n_annotators: int) -> None:
    both = (pool.label != TIE) & (pool.gt_label != TIE)
    agreement = float(np.mean(pool.label[both] == pool.gt_label[both])) if both.any() else float("nan")
    causes = disagreement_sources(pool)
    preset = pool.metadata["crowd"].get("preset")
    print(f"wrote {out}: {pool.n_labels} labels on {pool.n_pairs} pairs by {n_annotators} annotators "
          f"(preset {preset}); tie rate {float(np.mean(pool.label == TIE)):.3f}, agreement with the task-reward "
          f"teacher {agreement:.3f}; of the crowd's disagreements {causes['type_share']:.2f} come from types")
