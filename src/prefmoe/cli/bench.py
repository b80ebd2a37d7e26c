"""`prefmoe bench speed`: FLOP-accounted throughput of reward training, relabeling and IQL against the machine's
matmul peak, measured in one run (prefmoe.bench.speed)."""

from __future__ import annotations

import argparse

from prefmoe.atomic import json_text
from prefmoe.cli.threads import THREADS_HELP, set_threads
from prefmoe.errors import PrefMoEError

WHATS = ("reward", "relabel", "iql", "all")


def register(sub: argparse._SubParsersAction) -> None:
    from prefmoe.models.config import MODEL_PRESETS
    from prefmoe.training.config import PRECISIONS

    p = sub.add_parser("bench", help="benchmarks: speed of training, relabeling and IQL against the machine's peak")
    bench_sub = p.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
    from prefmoe.cli.sweep import register_spec_runner

    register_spec_runner(bench_sub)  # `prefmoe bench table1|experts|noise|annotators|spec PATH ...`
    p.set_defaults(func=lambda args: p.print_help() or 0)

    sp = bench_sub.add_parser("speed", help="pairs/s, transitions/s, updates/s, GFLOP/s, fraction of peak, peak RSS")
    sp.add_argument("--what", default="reward", choices=WHATS, help="which workloads (default reward)")
    sp.add_argument("--preset", default="cpu", choices=tuple(MODEL_PRESETS),
                    help="model preset the models are built at")
    sp.add_argument("--models", nargs="+", metavar="MODEL", help="reward models (default mr pt prefmmt prefmoe)")
    sp.add_argument("--threads", type=int, metavar="N", help=THREADS_HELP)
    sp.add_argument("--repeats", type=int, default=5, metavar="R",
                    help="timed rounds per workload; medians are reported (default 5)")
    sp.add_argument("--precision", nargs="+", default=["fp32"], choices=PRECISIONS,
                    help="reward-training precisions; non-fp32 rows are keyed MODEL@bf16 (default fp32)")
    sp.add_argument("--json", action="store_true", help="print the report as JSON")
    sp.set_defaults(func=run_speed)


def run_speed(args: argparse.Namespace) -> int:
    from prefmoe.bench.speed import REWARD_MODELS, bench_speed
    from prefmoe.models.registry import check_model

    set_threads(args.threads)
    if args.repeats < 1:
        raise PrefMoEError(f"--repeats must be at least 1, got {args.repeats}")
    models = args.models or list(REWARD_MODELS)
    for model in models:
        check_model(model)
    import torch

    report = bench_speed(args.what, args.preset, models, repeats=args.repeats, precisions=args.precision)
    report["peak"]["threads"] = torch.get_num_threads()
    if args.json:
        print(json_text(report), end="")
        return 0
    peak = report["peak"]
    print(f"matmul peak: fp32 {peak['fp32_gflops']:.1f} GFLOP/s, bf16 {peak['bf16_gflops']:.1f} GFLOP/s "
          f"({peak['threads']} threads)")
    for name, row in report.items():
        if name == "peak":
            continue
        parts = [f"{name:16s}"]
        for key, fmt in (("pairs_per_s", "{:9.1f} pairs/s"), ("transitions_per_s", "{:10.0f} transitions/s"),
                         ("updates_per_s", "{:8.1f} updates/s"), ("gflops", "{:7.1f} GFLOP/s"),
                         ("fraction_of_peak", "{:6.1%} of fp32 peak"), ("peak_rss_mb", "RSS {:.0f} MB"),
                         ("speedup_vs_plain", "{:.2f}x the plain CORL update"),
                         ("stacked_speedup", "stacked seeds {:.2f}x separate runs")):
            if key in row:
                parts.append(fmt.format(row[key]))
        print("  ".join(parts))
    return 0
