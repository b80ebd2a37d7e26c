"""Do PrefMoE's router variants route the planted feature switch? Accuracy, routing MI and AMI with the feature
on held-out pairs, per model and seed, in the planted test's setting.

The planted switch (`tests/training/planted.py::two_criteria`): the preferred segment has the larger sum of
action[0] where obs[0] is near +1 and the smaller where it is near -1; 600 training and 600 test pairs, K = 2
experts, smoke preset, 10 epochs at lr 2e-3, one torch thread (issue 19's table in docs/results/router-cpu/README.md).

    .venv/bin/python benchmarks/router_planted_switch.py --models prefmoe prefmoe-router-likelihood --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for tests.training.planted

from tests.training.planted import two_criteria  # noqa: E402

from prefmoe.training.metrics import evaluate_reward_model  # noqa: E402
from prefmoe.training.run import train_reward_model  # noqa: E402

N_TRAIN = 600


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["prefmoe", "prefmoe-router-likelihood"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    args = parser.parse_args()
    torch.set_num_threads(1)
    ds, pool = two_criteria(n_pairs=2 * N_TRAIN)
    train, test = pool.select(np.arange(N_TRAIN)), pool.select(np.arange(N_TRAIN, pool.n_labels))
    with tempfile.TemporaryDirectory() as tmp:
        for model in args.models:
            for seed in args.seeds:
                start = time.perf_counter()
                run = train_reward_model(ds, train, model=model, preset="smoke", out=Path(tmp) / f"{model}-{seed}",
                                         seed=seed, device="cpu", model_overrides={"experts": 2},
                                         train_overrides={"epochs": 10, "lr": 2e-3})
                m = evaluate_reward_model(run.model, run.config, ds, test, n_shuffles=200)
                r = m["routing"]
                print(json.dumps({"model": model, "seed": seed, "accuracy": round(m["val_accuracy"], 3),
                                  "mutual_information": round(r["mutual_information"], 3),
                                  "ami_feature": round(r["ami_type"], 3),
                                  "ami_null_p95": round(r["ami_type_null"]["null_p95"], 3),
                                  "seconds": round(time.perf_counter() - start, 1)}), flush=True)


if __name__ == "__main__":
    main()
