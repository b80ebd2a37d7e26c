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

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for tests.training.planted

from tests.training.planted import train_and_test, two_criteria  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["prefmoe", "prefmoe-router-likelihood"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        for model in args.models:
            for seed in args.seeds:
                start = time.perf_counter()
                m = train_and_test(Path(tmp) / f"s{seed}", two_criteria, model, epochs=10, lr=2e-3, seed=seed,
                                   experts=2)
                r = m["routing"]
                print(json.dumps({"model": model, "seed": seed, "accuracy": round(m["val_accuracy"], 3),
                                  "mutual_information": round(r["mutual_information"], 3),
                                  "ami_feature": round(r["ami_type"], 3),
                                  "ami_null_p95": round(r["ami_type_null"]["null_p95"], 3),
                                  "seconds": round(time.perf_counter() - start, 1)}), flush=True)


if __name__ == "__main__":
    main()
