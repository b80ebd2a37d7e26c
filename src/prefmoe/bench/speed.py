"""FLOP-accounted speed benchmarks (`prefmoe bench speed`): the machine's matmul peak, reward-model training
throughput, relabeling and IQL updates, all measured in one process so the fractions of peak are comparable.

Model FLOPs are counted with torch's FLOP counter over one forward + backward with attention forced onto its math
formulation (`q k^T` and `p v` as batched matmuls), so the count is the model's and does not depend on which fused
kernel ran; elementwise work (softmax, LayerNorm, dropout, AdamW) is not counted, as is usual for "model FLOPs".
"""

from __future__ import annotations

import resource
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from prefmoe.models.base import RewardModel
from prefmoe.models.config import model_preset
from prefmoe.models.registry import build_model
from prefmoe.training.batches import SegmentBatch
from prefmoe.training.config import train_preset
from prefmoe.training.loss import preference_loss
from prefmoe.training.trainer import training_step

REWARD_MODELS = ("mr", "pt", "prefmmt", "prefmoe")
# Pairs per timed step: the cpu preset's own batch; at the paper preset (segment 200, width 256) a smaller batch
# keeps a step around a second on 2 cores. Rates are per pair, which depends little on the batch at these sizes.
TIMING_BATCH = {"smoke": 64, "cpu": 256, "paper": 32}


def peak_rss_mb() -> float:
    """The process's peak resident set so far (MB): ru_maxrss is KiB on Linux, bytes on macOS."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024


def matmul_peak(dtype: torch.dtype = torch.float32, n: int = 2048, repeats: int = 5, min_s: float = 0.3) -> float:
    """Sustained GFLOP/s of n x n matmuls in `dtype` (median over `repeats` timings of at least `min_s` each)."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    out = torch.empty(n, n, dtype=dtype)
    torch.mm(a, b, out=out)  # warm-up: thread pool, packing buffers
    rates = []
    for _ in range(repeats):
        count, t0 = 0, time.perf_counter()
        while True:
            torch.mm(a, b, out=out)
            count += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= min_s:
                break
        rates.append(2.0 * n**3 * count / elapsed / 1e9)
    return statistics.median(rates)


def random_pair_batch(pairs: int, segment: int, obs_dim: int, act_dim: int, seed: int = 0) -> SegmentBatch:
    """2 * pairs full-length segments of Gaussian observations and uniform actions, with their labels' layout."""
    g = torch.Generator().manual_seed(seed)
    n = 2 * pairs
    return SegmentBatch(
        observations=torch.randn(n, segment, obs_dim, generator=g),
        actions=torch.rand(n, segment, act_dim, generator=g) * 2 - 1,
        timesteps=torch.arange(1, segment + 1).expand(n, segment).clone(),
        mask=torch.ones(n, segment, dtype=torch.bool),
    )


def step_flops(model: RewardModel, batch: SegmentBatch, labels: torch.Tensor) -> float:
    """Model FLOPs of one forward + backward on `batch` (attention counted in its math form)."""
    counter = FlopCounterMode(display=False)
    with sdpa_kernel(SDPBackend.MATH), counter:
        out = model(batch.observations, batch.actions, batch.timesteps, batch.mask)
        preference_loss(out, labels).backward()
    model.zero_grad(set_to_none=True)
    return float(counter.get_total_flops())


class RewardWorkload:
    """One reward model training on a fixed random pair batch: `run(steps)` times `steps` optimizer steps."""

    def __init__(self, model: RewardModel, batch: SegmentBatch, labels: torch.Tensor, precision: str = "fp32",
                 lr: float = 1e-4) -> None:
        self.model = model.train()
        self.batch, self.labels, self.precision = batch, labels, precision
        self.optimizer = torch.optim.AdamW(model.parameters(), lr=lr)
        self.pairs = labels.shape[0]
        self.flops = step_flops(model, batch, labels)

    def run(self, steps: int) -> float:
        """Seconds per step over `steps` steps."""
        t0 = time.perf_counter()
        for _ in range(steps):
            training_step(self.model, self.optimizer, self.batch, self.labels, preference_loss,
                          precision=self.precision)
        return (time.perf_counter() - t0) / steps


def reward_workload(name: str, preset: str = "cpu", pairs: int | None = None, precision: str = "fp32",
                    obs_dim: int = 17, act_dim: int = 6, seed: int = 0,
                    build: Callable[..., RewardModel] = build_model, **model_overrides: Any) -> RewardWorkload:
    """The training workload of model `name` at `preset` (hopper's dims by default); `build` swaps the model code
    (a before/after comparison passes an older registry's build_model)."""
    config = model_preset(preset).replace(**model_overrides)
    pairs = pairs or TIMING_BATCH.get(preset, train_preset(preset).batch_size)
    torch.manual_seed(seed)
    model = build(name, config, obs_dim, act_dim)
    batch = random_pair_batch(pairs, config.max_timestep, obs_dim, act_dim, seed)
    model.fit_normalizer(batch.observations.reshape(-1, obs_dim))
    labels = (torch.rand(pairs, generator=torch.Generator().manual_seed(seed + 1)) > 0.5).float()
    return RewardWorkload(model, batch, labels, precision=precision)


def time_workloads(workloads: dict[str, RewardWorkload], repeats: int = 5, steps: int = 3, warmup: int = 1
                   ) -> dict[str, list[float]]:
    """Seconds per step of each workload, `repeats` timings each, interleaved round-robin so that a change in the
    machine's load hits every workload alike."""
    for w in workloads.values():
        w.run(warmup)
    times: dict[str, list[float]] = {key: [] for key in workloads}
    for _ in range(repeats):
        for key, w in workloads.items():
            times[key].append(w.run(steps))
    return times


def reward_row(w: RewardWorkload, seconds: Sequence[float], fp32_peak: float) -> dict[str, Any]:
    s = statistics.median(seconds)
    gflops = w.flops / s / 1e9
    return {
        "pairs_per_s": w.pairs / s,
        "step_s": s,
        "step_s_all": list(seconds),
        "gflops": gflops,
        "fraction_of_peak": gflops / fp32_peak,
        "gflop_per_pair": w.flops / w.pairs / 1e9,
        "pairs_per_step": w.pairs,
        "precision": w.precision,
        "parameters": w.model.n_parameters(),
        "peak_rss_mb": peak_rss_mb(),
    }


def bench_reward(models: Sequence[str] = REWARD_MODELS, preset: str = "cpu", repeats: int = 5, steps: int = 3,
                 precisions: Sequence[str] = ("fp32",), pairs: int | None = None) -> dict[str, Any]:
    """{"peak": {fp32_gflops, bf16_gflops}, model: {pairs_per_s, gflops, fraction_of_peak, peak_rss_mb, ...}}.

    With several precisions the keys are "model" for fp32 and "model@bf16" for the others. peak_rss_mb is the
    process peak after building that model's workload (models are built in the order given).
    """
    peak = {"fp32_gflops": matmul_peak(torch.float32), "bf16_gflops": matmul_peak(torch.bfloat16)}
    workloads: dict[str, RewardWorkload] = {}
    rss: dict[str, float] = {}
    for name in models:
        for precision in precisions:
            key = name if precision == "fp32" else f"{name}@{precision}"
            workloads[key] = reward_workload(name, preset, pairs=pairs, precision=precision)
            workloads[key].run(1)
            rss[key] = peak_rss_mb()
    times = time_workloads(workloads, repeats=repeats, steps=steps)
    result: dict[str, Any] = {"peak": peak}
    for key, w in workloads.items():
        result[key] = reward_row(w, times[key], peak["fp32_gflops"]) | {"peak_rss_mb": rss[key]}
    return result


def iql_flops(agent: Any, batch: Any) -> float:
    """Model FLOPs of one IQL update (its forward and backward; the Adam step is elementwise)."""
    counter = FlopCounterMode(display=False)
    with counter:
        agent.update(batch, 0)
    return float(counter.get_total_flops())


SPLIT = 5
"""bench_iql times each repeat as this many short interleaved rounds."""


class IQLWorkload:
    """`run(steps)`: seconds per call of `steps` calls of `update(step)`, each doing `updates` IQL updates."""

    def __init__(self, update: Callable[[int], Any], updates: int = 1) -> None:
        self.update, self.updates, self.step = update, updates, 0

    def run(self, steps: int) -> float:
        t0 = time.perf_counter()
        for _ in range(steps):
            self.update(self.step)
            self.step += 1
        return (time.perf_counter() - t0) / steps


def bench_iql(obs_dim: int = 17, act_dim: int = 6, batch_size: int = 256, updates: int = 50, repeats: int = 5,
              n_transitions: int = 100_000, seed: int = 0, fp32_peak: float | None = None, hidden_dim: int = 256,
              seeds: int = 5, compiled: bool = False) -> dict[str, Any]:
    """The project's IQL update (prefmoe.rl.iql) against CORL's plain PyTorch one, and `seeds` seeds as one batched
    model (prefmoe.rl.multiseed) against as many separate runs, at the reference size (2 x 256 networks, batch
    256) on random transitions, batches drawn from the replay tensor as in training; all on the same cores.

    {updates_per_s (ours), plain_updates_per_s, speedup_vs_plain, stacked_updates_per_s and
    separate_updates_per_s (updates of all seeds together per second), stacked_speedup, gflops, fraction_of_peak,
    ...}. Each pair is timed in `repeats` x SPLIT short interleaved rounds (after a warm-up) and the speedups are
    the medians of the per-round ratios, so a change in the machine's load hits both sides of a ratio alike.
    `compiled` adds the update with IQLConfig.compile (compiled_updates_per_s, compiled_speedup_vs_plain, and
    compile_s, the first call's time; tens of seconds, hence off by default).
    """
    from dataclasses import replace

    from prefmoe.bench.iql_plain import PlainIQL, PlainReplay
    from prefmoe.rl.config import IQLConfig
    from prefmoe.rl.iql import IQL
    from prefmoe.rl.multiseed import StackedIQL
    from prefmoe.rl.replay import TransitionBuffer

    cpu = torch.device("cpu")
    config = IQLConfig(batch_size=batch_size, hidden_dim=hidden_dim, expectile=0.7, beta=3.0, steps=1_000_000,
                       seed=seed, device="cpu")
    data = torch.randn(n_transitions, 2 * obs_dim + act_dim + 2, generator=torch.Generator().manual_seed(seed))
    buffer = TransitionBuffer(data, obs_dim, act_dim)
    plain_buffer = PlainReplay(data, obs_dim, act_dim, seed)

    def agents(n: int) -> tuple[list[IQL], list[torch.Generator]]:
        return ([IQL(obs_dim, act_dim, config, torch.Generator().manual_seed(seed + s), cpu) for s in range(n)],
                [torch.Generator().manual_seed(seed + 1000 + s) for s in range(n)])

    plain = PlainIQL(obs_dim, act_dim, hidden_dim, steps=config.steps)
    (ours,), (ours_gen,) = agents(1)
    separate, separate_gens = agents(seeds)
    members, stacked_gens = agents(seeds)
    stacked = StackedIQL(members)
    flops = iql_flops(ours, buffer.sample(batch_size, ours_gen))
    workloads = {
        "plain": IQLWorkload(lambda i: plain.train(*plain_buffer.sample(batch_size))),
        "ours": IQLWorkload(lambda i: ours.update(buffer.sample(batch_size, ours_gen), i)),
    }
    extra: dict[str, Any] = {}
    if compiled:
        fast = IQL(obs_dim, act_dim, replace(config, compile=True), torch.Generator().manual_seed(seed), cpu)
        t0 = time.perf_counter()
        fast.update(buffer.sample(batch_size, ours_gen), 0)
        extra["compile_s"] = time.perf_counter() - t0
        workloads["compiled"] = IQLWorkload(lambda i: fast.update(buffer.sample(batch_size, ours_gen), i))
    # short interleaved rounds (SPLIT per repeat), so that load changes on a shared machine hit both sides alike
    single = time_workloads(workloads, repeats=repeats * SPLIT, steps=max(1, updates // SPLIT), warmup=updates)
    several = time_workloads({
        "separate": IQLWorkload(lambda i: [a.update(buffer.sample(batch_size, g), i)
                                           for a, g in zip(separate, separate_gens, strict=True)], seeds),
        "stacked": IQLWorkload(lambda i: stacked.update(buffer.sample_members(batch_size, stacked_gens), i), seeds),
    }, repeats=repeats * SPLIT, steps=max(1, updates // seeds // SPLIT), warmup=max(1, updates // seeds))

    def rates(seconds: list[float], per_call: int = 1) -> list[float]:
        return [per_call / t for t in seconds]

    ours_rates, plain_rates = rates(single["ours"]), rates(single["plain"])
    stacked_rates, separate_rates = rates(several["stacked"], seeds), rates(several["separate"], seeds)
    rate = statistics.median(ours_rates)
    peak = fp32_peak or matmul_peak(torch.float32)
    if compiled:
        compiled_rates = rates(single["compiled"])
        extra.update({"compiled_updates_per_s": statistics.median(compiled_rates),
                      "compiled_updates_per_s_all": compiled_rates,
                      "compiled_speedup_vs_plain": statistics.median(
                          a / b for a, b in zip(compiled_rates, plain_rates, strict=True))})
    return {
        "updates_per_s": rate, "updates_per_s_all": ours_rates,
        "plain_updates_per_s": statistics.median(plain_rates), "plain_updates_per_s_all": plain_rates,
        "speedup_vs_plain": statistics.median(a / b for a, b in zip(ours_rates, plain_rates, strict=True)),
        "seeds": seeds,
        "stacked_updates_per_s": statistics.median(stacked_rates), "stacked_updates_per_s_all": stacked_rates,
        "separate_updates_per_s": statistics.median(separate_rates), "separate_updates_per_s_all": separate_rates,
        "stacked_speedup": statistics.median(a / b for a, b in zip(stacked_rates, separate_rates, strict=True)),
        "gflops": flops * rate / 1e9, "fraction_of_peak": flops * rate / 1e9 / peak, "batch_size": batch_size,
        "threads": torch.get_num_threads(), "peak_rss_mb": peak_rss_mb(), **extra,
    }


WHATS = ("reward", "relabel", "iql", "all")


def bench_speed(what: str = "reward", preset: str = "cpu", models: Sequence[str] = REWARD_MODELS, repeats: int = 5,
                precisions: Sequence[str] = ("fp32",), relabel_transitions: int = 20_000) -> dict[str, Any]:
    """The `prefmoe bench speed` report: {"peak": {...}, model: {pairs_per_s, ..., transitions_per_s}, "iql": {...}}.

    reward: each model's training rate; relabel: adds `transitions_per_s` (and relabel_gflops) per model, from
    prefmoe.bench.relabel_speed.measure_relabel_speed; iql: adds an "iql" entry with `updates_per_s`; all: everything.
    """
    from prefmoe.errors import PrefMoEError

    if what not in WHATS:
        raise PrefMoEError(f"bench speed: unknown --what {what!r} (choose from {', '.join(WHATS)})")
    if what in ("reward", "all"):
        result = bench_reward(models, preset, repeats=repeats, precisions=precisions)
    else:
        result = {"peak": {"fp32_gflops": matmul_peak(torch.float32), "bf16_gflops": matmul_peak(torch.bfloat16)}}
    peak = result["peak"]["fp32_gflops"]
    if what in ("relabel", "all"):
        from prefmoe.bench.relabel_speed import measure_relabel_speed

        for name, row in measure_relabel_speed(models, preset, n_transitions=relabel_transitions).items():
            entry = result.setdefault(name, {})
            entry.update({"transitions_per_s": row["transitions_per_s"], "relabel_gflops": row["gflops_per_s"],
                          "relabel_fraction_of_peak": row["gflops_per_s"] / peak})
            entry.setdefault("peak_rss_mb", peak_rss_mb())
    if what in ("iql", "all"):
        result["iql"] = bench_iql(repeats=repeats, fp32_peak=peak)
    result["peak"]["peak_rss_mb"] = peak_rss_mb()
    return result
