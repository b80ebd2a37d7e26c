"""IQL update speed: the readable autograd update (prefmoe.rl.iql, compiled and not) against CORL's plain update
(prefmoe.bench.iql_plain), 5 seeds as one stacked model against 5 separate runs, and, with --baseline, the
hand-written gradient path that the autograd update replaced; all in ONE process, the workloads interleaved round
by round.

The hand-written path was kept as an opt-in (IQLConfig.hand_gradients) only while it measured at least 1.2x the
compiled reference; it measured 1.10x (docs/performance.md) and was removed. Its last version is commit 18f36e1,
copied as the package `prefmoe_base` (as for benchmarks/reward_speed_before_after.py):

    mkdir -p /tmp/iql_base && git archive 18f36e1 src/prefmoe | tar -x -C /tmp/iql_base
    mv /tmp/iql_base/src/prefmoe /tmp/iql_base/prefmoe_base
    grep -rl "prefmoe\\." /tmp/iql_base/prefmoe_base \\
        | xargs sed -i -E 's/(from|import) prefmoe\\./\\1 prefmoe_base./g'
    .venv/bin/python benchmarks/iql_hand_vs_reference.py --threads 1 --baseline /tmp/iql_base

Every workload trains its own IQL from the same seed on batches of the same random data (hopper's dims, batch
256, 2 x 256 networks). The result is the median updates/s of each (member updates for the stacked and separate
seeds) and the median over rounds of each workload's rate over the compiled reference's in the same round.
"""

from __future__ import annotations

import argparse
import importlib
import json
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from typing import Any

import torch

from prefmoe.bench.iql_plain import PlainIQL, PlainReplay
from prefmoe.rl.config import IQLConfig
from prefmoe.rl.iql import IQL
from prefmoe.rl.multiseed import StackedIQL
from prefmoe.rl.replay import Batch, TransitionBuffer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--baseline", help="folder holding prefmoe_base (commit 18f36e1): adds the hand-written rows")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--updates", type=int, default=20, help="updates per workload per round")
    p.add_argument("--seeds", type=int, default=5, help="seeds of the stacked-vs-separate rows (1: none)")
    p.add_argument("--warmup", type=int, default=5, help="updates per workload before timing (compiles)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    obs_dim, act_dim, batch_size, n = 17, 6, 256, 100_000
    g = torch.Generator().manual_seed(0)
    data = torch.cat([torch.randn(n, obs_dim, generator=g), torch.rand(n, act_dim, generator=g) * 2 - 1,
                      torch.randn(n, 1, generator=g), torch.randn(n, obs_dim, generator=g),
                      (torch.rand(n, 1, generator=g) < 0.01).float()], 1)
    buffer = TransitionBuffer(data, obs_dim, act_dim)
    fields = {"batch_size": batch_size, "hidden_dim": 256, "expectile": 0.7, "beta": 3.0, "steps": 1_000_000,
              "device": "cpu"}
    config = IQLConfig(**fields)
    cpu = torch.device("cpu")

    def agent(cls: Any, cfg: Any) -> Any:
        return cls(obs_dim, act_dim, cfg, torch.Generator().manual_seed(0), cpu)

    agents = {
        "reference": agent(IQL, config),
        "reference_compiled": agent(IQL, replace(config, compile=True)),
    }
    hand_config = None
    if args.baseline:
        sys.path.insert(0, args.baseline)
        base = importlib.import_module("prefmoe_base.rl.iql")
        base_multiseed = importlib.import_module("prefmoe_base.rl.multiseed")
        hand_config = importlib.import_module("prefmoe_base.rl.config").IQLConfig(**fields, hand_gradients=True)
        agents["hand"] = agent(base.IQL, hand_config)
        agents["hand_compiled"] = agent(base.IQL, replace(hand_config, compile=True))
    plain = PlainIQL(obs_dim, act_dim, 256, steps=config.steps)
    plain_buffer = PlainReplay(data, obs_dim, act_dim, 0)
    updates: dict[str, Any] = {k: a.update for k, a in agents.items()}
    updates["plain"] = lambda batch, step: plain.train(*plain_buffer.sample(batch_size))
    per_call = dict.fromkeys(updates, 1)
    if args.seeds > 1:
        separate = [agent(IQL, replace(config, seed=s)) for s in range(args.seeds)]
        updates["separate"] = lambda batch, step: [a.update(batch, step) for a in separate]
        stacked = StackedIQL([agent(IQL, config) for _ in range(args.seeds)])
        updates["stacked"] = lambda batch, step: stacked.update(_members(batch, args.seeds), step)
        if hand_config is not None:
            hand_stacked = base_multiseed.StackedIQL([agent(base.IQL, hand_config) for _ in range(args.seeds)])
            updates["hand_stacked"] = lambda batch, step: hand_stacked.update(_members(batch, args.seeds), step)
        per_call.update(dict.fromkeys(("separate", "stacked", "hand_stacked"), args.seeds))
    gens = {k: torch.Generator().manual_seed(1) for k in updates}
    steps = dict.fromkeys(updates, 0)

    def run(key: str, n: int) -> float:
        """Updates per second (member updates for the stacked and separate seeds) over n calls."""
        t0 = time.perf_counter()
        for _ in range(n):
            updates[key](buffer.sample(batch_size, gens[key]), steps[key])
            steps[key] += 1
        return n * per_call[key] / (time.perf_counter() - t0)

    compile_s = {}
    for key in updates:
        t0 = time.perf_counter()
        run(key, args.warmup)
        compile_s[key] = round(time.perf_counter() - t0, 1)
    rates: dict[str, list[float]] = {k: [] for k in updates}
    for _ in range(args.rounds):
        for key in updates:
            rates[key].append(run(key, args.updates))
    ref = rates["reference_compiled"]
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    out = {"threads": args.threads, "rounds": args.rounds, "updates_per_round": args.updates,
           "warmup_s": compile_s, "uptime_after": uptime,
           "compiled_reference_served": agents["reference_compiled"].losses.compiled_calls,
           "updates_per_s": {k: statistics.median(v) for k, v in rates.items()},
           "ratio_to_compiled_reference": {k: statistics.median(a / b for a, b in zip(v, ref, strict=True))
                                           for k, v in rates.items()},
           "rates_all": rates}
    if args.seeds > 1:
        sep = rates["separate"]
        out["ratio_to_separate_seeds"] = {k: statistics.median(a / b for a, b in zip(rates[k], sep, strict=True))
                                          for k in ("stacked", "hand_stacked") if k in rates}
    print(json.dumps(out, indent=1))


def _members(batch: Batch, n: int) -> Batch:
    """The same batch for each of n members (fields (n, B, ...)): the timing does not depend on the rows."""
    return Batch(*(field.unsqueeze(0).expand(n, *field.shape).contiguous() for field in batch))


if __name__ == "__main__":
    main()
