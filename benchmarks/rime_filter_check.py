"""Does RIME's discriminator find the wrong labels? RIME vs mr-ensemble on two noisy pools of hopper-medium-replay.

Pools (2,000 pairs, 50-step segments): `flip` = the crowd `oracle` preset with 30% of the non-tie labels flipped
at random (prefs.corruption.flip_labels), and `types` = the crowd `types` preset (disagreement from mixed annotator
types, no flips). For each pool both models are trained with RIME's optimizer (Adam 3e-4, warm-up over 30% of the
epochs); the script prints and writes (to OUT/rime_filter_check.json) the discriminator's diagnostics averaged
over the epochs after warm-up (from each run's metrics.csv), the precision of a random subset of the training
split of the same size as the trusted set, and each model's val / gt accuracy at its best-on-validation and at its
last checkpoint. Rerunning with the same --out reuses finished runs. At the cpu preset on 2 cores one run of 20
epochs takes about 10 minutes.

    .venv/bin/python benchmarks/rime_filter_check.py --epochs 20 --out runs/rime_check
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from prefmoe.atomic import write_json
from prefmoe.data.locate import load_dataset
from prefmoe.models.base import MODELS
from prefmoe.models.registry import model_names
from prefmoe.prefs.corruption import flip_labels
from prefmoe.prefs.crowd import crowd_config, simulate_pool
from prefmoe.prefs.pool import PreferencePool
from prefmoe.training.config import train_preset
from prefmoe.training.metrics import evaluate_reward_model
from prefmoe.training.rime import model_train_config, random_subset_precision
from prefmoe.training.run import load_reward_model, train_reward_model
from prefmoe.training.run_dir import RunDir

DATASET = Path(__file__).resolve().parents[2] / "shared" / "data" / "hopper-medium-replay.hdf5"


def pools(dataset, n_pairs: int, segment_len: int, seed: int) -> dict[str, PreferencePool]:
    oracle = simulate_pool(dataset, crowd_config("oracle", seed=seed), n_pairs, segment_len, preset="oracle")
    types = simulate_pool(dataset, crowd_config("types", seed=seed), n_pairs, segment_len, preset="types")
    return {"flip": flip_labels(oracle, 0.3, seed), "types": types}


def run_one(dataset, pool: PreferencePool, model: str, epochs: int, batch_size: int, out: Path, seed: int) -> dict:
    """Train (or reuse a finished run in `out`) and report both checkpoints and the filter's diagnostics.

    The best-on-validation checkpoint is chosen on noisy validation labels, which favour an early, unconfident
    model; the last checkpoint is the model after all epochs. Both are evaluated.
    """
    tcfg = model_train_config(MODELS[model], train_preset("cpu"), {"epochs": epochs, "batch_size": batch_size})
    result = train_reward_model(dataset, pool, model=model, preset="cpu", out=out, seed=seed, device="cpu",
                                train_overrides=tcfg.to_dict())
    report: dict = {"best_epoch": result.summary.get("best_epoch")}
    for checkpoint in ("best", "last"):
        net, config = load_reward_model(out, checkpoint=checkpoint)
        evald = evaluate_reward_model(net, config, dataset, pool, n_shuffles=0)
        report[checkpoint] = {k: evald.get(k) for k in ("val_accuracy", "gt_accuracy", "return_spearman",
                                                        "bayes_ceiling")}
    rows = RunDir(out).read_metrics()
    if rows and "rime/trust_ratio" in rows[0]:
        after = [r for r in rows if r["rime/flipping"] > 0] or rows[-1:]
        report["rime_after_warmup_mean"] = {k: float(np.nanmean([r[k] for r in after]))
                                            for k in sorted(after[0]) if k.startswith("rime/")}
        report["rime_last_epoch"] = {k: v for k, v in rows[-1].items() if k.startswith("rime/")}
        train_pool, _ = pool.split(tcfg.val_fraction, seed)
        size = int(round(report["rime_after_warmup_mean"]["rime/trust_ratio"] * train_pool.n_labels))
        report["random_subset_precision"] = float(np.mean(
            [random_subset_precision(train_pool, size, seed=s) for s in range(20)]))
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=str(DATASET))
    parser.add_argument("--pairs", type=int, default=2000)
    parser.add_argument("--segment", type=int, default=50)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=64, help="64 as in Uni-RLHF: 4x the updates of 256 per epoch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pools", default="flip,types")
    parser.add_argument("--models", default="rime,mr-ensemble")
    parser.add_argument("--out", default="runs/rime_check")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model_names()  # registers every model
    dataset = load_dataset(args.dataset)
    out = Path(args.out)
    results: dict[str, dict] = {}
    for name, pool in pools(dataset, args.pairs, args.segment, args.seed).items():
        if name not in args.pools.split(","):
            continue
        for model in args.models.split(","):
            key = f"{name}/{model}"
            results[key] = run_one(dataset, pool, model, args.epochs, args.batch_size, out / name / model, args.seed)
            brief = {k: v for k, v in results[key].items() if k != "rime_last_epoch"}
            print(key, json.dumps(brief, indent=1), flush=True)
            out.mkdir(parents=True, exist_ok=True)
            write_json(out / "rime_filter_check.json", results)


if __name__ == "__main__":
    main()
