"""bf16 vs fp32 reward training: validation accuracy over seeds on one pool, and the wall time of each run.

    .venv/bin/python benchmarks/bf16_accuracy_check.py --dataset D.hdf5 --labels P.pool --model pt --epochs 15 \\
        --seeds 0 1 2 --out /tmp/bf16check

Runs train one after another in this process (1 thread), alternating precisions seed by seed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from prefmoe.training.run import train_reward_model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True)
    p.add_argument("--labels", required=True)
    p.add_argument("--model", default="pt")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows: dict[str, list[dict[str, float]]] = {"fp32": [], "bf16": []}
    for seed in args.seeds:
        for precision in ("fp32", "bf16"):
            t0 = time.perf_counter()
            result = train_reward_model(
                args.dataset, args.labels, model=args.model, preset=args.preset, seed=seed, device="cpu",
                out=Path(args.out) / f"{args.model}-{precision}-s{seed}",
                train_overrides={"epochs": args.epochs, "precision": precision})
            rows[precision].append({"seed": seed, "best_val_accuracy": result.summary["best_val_accuracy"],
                                    "best_val_loss": result.summary["best_val_loss"],
                                    "wall_s": time.perf_counter() - t0})
    report: dict[str, object] = {"model": args.model, "preset": args.preset, "epochs": args.epochs, "runs": rows}
    for precision, runs in rows.items():
        acc = [r["best_val_accuracy"] for r in runs]
        report[precision] = {"val_accuracy_mean": statistics.mean(acc),
                             "val_accuracy_sd": statistics.stdev(acc) if len(acc) > 1 else 0.0,
                             "wall_s_mean": statistics.mean(r["wall_s"] for r in runs)}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
