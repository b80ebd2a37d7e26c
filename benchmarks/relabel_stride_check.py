"""How far is the strided relabel (`prefmoe relabel --stride S`) from the exact one, and how much faster is it?

For one trained reward model and one dataset, relabels with stride 1 (exact) and each S given, and reports per
stride: seconds and transitions/s, and the Spearman correlation of the rewards with the exact relabel and with the
task's true reward, per step and per episode return. Writes OUT (JSON) and prints a Markdown table. The effect on a
policy is measured separately by training IQL on `prefmoe relabel RUN --dataset D --readout last --stride S --out
D2` (see docs/performance.md; a stride approximates `last`, so it is named whatever the model's default readout).

    .venv/bin/python benchmarks/relabel_stride_check.py --run runs/demo-cpu/reward \\
        --dataset ~/.cache/prefmoe/datasets/button-press--f05c386d77--seed0--v0.1.0.hdf5 \\
        --strides 2 5 10 25 50 --threads 1 --out benchmarks/results/relabel_stride_button_press.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from prefmoe.atomic import write_json
from prefmoe.data.locate import load_dataset
from prefmoe.relabel.relabel import relabel_fidelity, relabel_horizon, relabel_rewards
from prefmoe.training.run import load_reward_model


def check(run: str, dataset_path: str, strides: list[int], threads: int) -> dict:
    torch.set_num_threads(threads)
    model, config = load_reward_model(run)
    dataset = load_dataset(dataset_path)
    horizon = relabel_horizon(config)
    rows, exact = [], None
    for stride in [1, *[s for s in strides if s != 1]]:
        start = time.perf_counter()
        learned = relabel_rewards(model, dataset, horizon, stride=stride, readout="last")  # strides approximate `last`
        seconds = time.perf_counter() - start
        if exact is None:
            exact = learned
        vs_exact = relabel_fidelity(dataset, learned, exact)
        vs_true = relabel_fidelity(dataset, learned)  # against the true reward (None values where it has none)
        rows.append({"stride": stride, "seconds": seconds, "transitions_per_s": dataset.n_transitions / seconds,
                     "exact_spearman_step": vs_exact["spearman_step"],
                     "exact_spearman_return": vs_exact["spearman_return"],
                     "true_spearman_step": vs_true["spearman_step"],
                     "true_spearman_return": vs_true["spearman_return"],
                     "max_abs_diff": float(np.max(np.abs(learned - exact)))})
    return {"run": run, "dataset": dataset_path, "model": config.get("model"), "horizon": horizon,
            "transitions": dataset.n_transitions, "threads": threads, "rows": rows}


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def table(result: dict) -> str:
    head = ("| stride | s | transitions/s | Spearman vs exact (step / return) | Spearman vs true (step / return) |\n"
            "|---|---|---|---|---|")
    lines = [f"| {r['stride']} | {r['seconds']:.1f} | {r['transitions_per_s']:,.0f} | "
             f"{_f(r['exact_spearman_step'])} / {_f(r['exact_spearman_return'])} | "
             f"{_f(r['true_spearman_step'])} / {_f(r['true_spearman_return'])} |" for r in result["rows"]]
    return "\n".join([head, *lines])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="reward-model run folder")
    p.add_argument("--dataset", required=True)
    p.add_argument("--strides", type=int, nargs="+", default=[2, 5, 10, 25, 50])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", required=True, help="JSON file to write")
    args = p.parse_args()
    result = check(args.run, args.dataset, args.strides, args.threads)
    write_json(args.out, result)
    print(table(result))


if __name__ == "__main__":
    main()
