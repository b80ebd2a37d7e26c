"""Reward-training speed before/after a change, measured in ONE process with the workloads interleaved.

The "before" code is a copy of the package renamed `prefmoe_base` (every `prefmoe.` import rewritten), e.g.:

    cp -r <old checkout>/src/prefmoe /tmp/perf_baseline/prefmoe_base
    grep -rl "prefmoe\\." /tmp/perf_baseline/prefmoe_base \\
        | xargs sed -i -E 's/(from|import) prefmoe\\./\\1 prefmoe_base./g'
    .venv/bin/python benchmarks/reward_speed_before_after.py --baseline /tmp/perf_baseline --preset cpu --threads 1

Both versions train through the current `training_step` on the same random batch; only the model code differs.
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys

import torch

from prefmoe.bench.speed import REWARD_MODELS, matmul_peak, reward_row, reward_workload, time_workloads


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--baseline", required=True, help="folder holding the prefmoe_base package")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--models", nargs="+", default=list(REWARD_MODELS))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--steps", type=int, default=2)
    p.add_argument("--pairs", type=int)
    p.add_argument("--bf16", action="store_true", help="also time the new code under bf16 autocast")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    sys.path.insert(0, args.baseline)
    base_registry = importlib.import_module("prefmoe_base.models.registry")
    peak = {"fp32_gflops": matmul_peak(torch.float32), "bf16_gflops": matmul_peak(torch.bfloat16)}
    workloads = {}
    for name in args.models:
        workloads[f"{name}/before"] = reward_workload(name, args.preset, pairs=args.pairs,
                                                      build=base_registry.build_model)
        workloads[f"{name}/after"] = reward_workload(name, args.preset, pairs=args.pairs)
        if args.bf16:
            workloads[f"{name}/after-bf16"] = reward_workload(name, args.preset, pairs=args.pairs, precision="bf16")
    times = time_workloads(workloads, repeats=args.repeats, steps=args.steps)
    rows = {k: reward_row(w, times[k], peak["fp32_gflops"]) for k, w in workloads.items()}
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(json.dumps({"peak": peak, "threads": args.threads, "preset": args.preset, "uptime_after": uptime,
                      "rows": rows}, indent=1))
    print(f"{'workload':24s} {'pairs/s':>9s} {'GFLOP/s':>8s} {'peak%':>6s}", file=sys.stderr)
    for k, r in rows.items():
        print(f"{k:24s} {r['pairs_per_s']:9.1f} {r['gflops']:8.1f} {100 * r['fraction_of_peak']:6.1f}",
              file=sys.stderr)


if __name__ == "__main__":
    main()
