"""Relabeling throughput: transitions per second of each reward model on random episodes (for `bench speed`).

The models are untrained (speed does not depend on the weights) at a model preset's size, relabeling with the
preset's window (max_timestep) and each model's own readout unless one is named (`last` computes only the last
position's output; `window` and the others run the whole window). FLOPs of one batch of the forward the readout
runs are counted with torch's FLOP counter, so the achieved model GFLOP/s can be set against the machine's matmul
peak.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from prefmoe.data.dataset import OfflineDataset
from prefmoe.models.config import model_preset
from prefmoe.models.registry import build_model
from prefmoe.relabel.relabel import model_readout, readout_name, relabel_rewards
from prefmoe.relabel.windows import iter_windows

SPEED_MODELS = ("mr", "pt", "prefmmt", "prefmoe")


def random_episodes(n_transitions: int, episode_length: int, obs_dim: int, act_dim: int, seed: int = 0
                    ) -> OfflineDataset:
    """Gaussian observations, uniform actions, episodes of `episode_length` steps (the last one may be shorter)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n_transitions + 1, obs_dim)).astype(np.float32)
    timeouts = (np.arange(n_transitions) % episode_length) == episode_length - 1
    return OfflineDataset(
        observations=obs[:-1], actions=rng.uniform(-1, 1, size=(n_transitions, act_dim)).astype(np.float32),
        rewards=rng.normal(size=n_transitions).astype(np.float32), next_observations=obs[1:],
        terminals=np.zeros(n_transitions, bool), timeouts=timeouts, source="<random episodes>",
    )


def _flops_per_window(model: torch.nn.Module, dataset: OfflineDataset, horizon: int, batch: int, last_only: bool
                      ) -> float:
    """FLOPs per window of one batch: of `last_step_rewards` where `last_only`, else of the whole forward."""
    wb = next(iter_windows(dataset, horizon, batch_size=batch))
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        if last_only:
            model.last_step_rewards(*wb.tensors(next(model.parameters()).device))
        else:
            model(*wb.tensors(next(model.parameters()).device))
    return counter.get_total_flops() / wb.targets.size


def measure_relabel_speed(models: Sequence[str] = SPEED_MODELS, preset: str = "cpu", n_transitions: int = 20_000,
                          episode_length: int = 1000, obs_dim: int = 17, act_dim: int = 6, batch_size: int = 256,
                          stride: int = 1, device: str = "cpu", seed: int = 0, readout: str | None = None
                          ) -> dict[str, dict[str, Any]]:
    """{model: {transitions_per_s, seconds, cpu_seconds, transitions, horizon, stride, readout, batch_size,
    parameters, gflops_per_s}}.

    `readout` None reads each sequence model with its `default_readout`; `stride` > 1 times the `last`
    approximation, so it reads with `last` (`markovian` for a Markovian model, which has no readout).

    Each model first relabels one batch untimed (allocator and kernel warm-up), then the whole dataset timed.
    transitions_per_s is wall-clock; cpu_seconds (this process's CPU time, all threads) tells a busy machine's
    waiting from the work itself.
    """
    dataset = random_episodes(n_transitions, episode_length, obs_dim, act_dim, seed)
    config = model_preset(preset).replace(dropout=0.0)
    horizon = config.max_timestep
    warm = random_episodes(min(batch_size, n_transitions), episode_length, obs_dim, act_dim, seed + 1)
    results: dict[str, dict[str, Any]] = {}
    for name in models:
        torch.manual_seed(seed)
        net = build_model(name, config, obs_dim, act_dim)
        net.fit_normalizer(dataset.observations)
        net.to(device).eval()
        window = 1 if net.markovian else horizon
        step_stride = 1 if net.markovian else stride
        read = "last" if net.markovian or step_stride > 1 else model_readout(net, readout)
        relabel_rewards(net, warm, horizon, batch_size=batch_size, stride=step_stride, readout=read)
        t0, c0 = time.perf_counter(), time.process_time()
        relabel_rewards(net, dataset, horizon, batch_size=batch_size, stride=step_stride, readout=read)
        seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
        windows = n_transitions / (horizon if read == "tiled" else step_stride)
        flops = _flops_per_window(net, dataset, window, batch_size * (horizon if net.markovian else 1),
                                  last_only=read == "last" and step_stride == 1)
        results[name] = {
            "transitions_per_s": n_transitions / seconds,
            "seconds": seconds,
            "cpu_seconds": cpu_seconds,
            "transitions": n_transitions,
            "horizon": window,
            "stride": step_stride,
            "readout": readout_name(net, read),
            "batch_size": batch_size,
            "parameters": net.n_parameters(),
            "gflops_per_s": flops * windows / seconds / 1e9,
        }
    return results
