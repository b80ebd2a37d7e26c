"""Looking inside a reward model along one episode: learned vs true per-step reward, and PrefMoE's routing.

The learned reward of step t is the relabeling one, read out as `prefmoe relabel` reads it (`readout`, by default
the model's own: prefmoe.relabel.relabel); the routing weights of step t are the gates g(sigma) of the causal
window ending at t.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from prefmoe.atomic import atomic_path
from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError
from prefmoe.models.base import RewardModel
from prefmoe.relabel.relabel import readout_name, relabel_rewards, true_rewards
from prefmoe.relabel.windows import iter_windows
from prefmoe.training.metrics import spearman


@dataclass
class EpisodeTrace:
    episode: int
    learned: np.ndarray  # (T,) learned per-step reward
    true: np.ndarray | None  # (T,) the task's reward, None when the dataset has none
    gates: np.ndarray | None  # (T, K) routing weights of the window ending at each step (PrefMoE only)
    readout: str = "last"  # how they were read (relabel.READOUTS; `markovian`: one transition each, as relabel says)


@torch.inference_mode()
def episode_trace(model: RewardModel, dataset: OfflineDataset, episode: int, horizon: int,
                  batch_size: int = 256, readout: str | None = None) -> EpisodeTrace:
    """Learned rewards (the relabel's, by `readout`; None: the model's `default_readout`) and per-window gates
    along `episode` of `dataset`."""
    one = dataset.episode_dataset(episode)
    learned = relabel_rewards(model, one, horizon, batch_size=batch_size, readout=readout)
    gates, device = [], next(model.parameters()).device
    for wb in iter_windows(one, 1 if model.markovian else horizon, batch_size=batch_size):
        out = model(*wb.tensors(device))
        if out.gates is None:
            break  # a model without a router
        gates.append(out.gates.float().cpu().numpy())
    truth = true_rewards(dataset)  # None only where the whole dataset's rewards are constant
    return EpisodeTrace(episode, learned, None if truth is None else truth[dataset.episode_slice(episode)],
                        np.concatenate(gates) if gates else None, readout_name(model, readout))


def plot_episode(trace: EpisodeTrace, path: str | os.PathLike[str], title: str = "") -> Path:
    """PNG at `path`: learned (right axis) and true (left axis) per-step reward; below, the gates as stacked areas."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    rows = 2 if trace.gates is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(10, 3.2 * rows), sharex=True, squeeze=False)
    steps = np.arange(1, trace.learned.size + 1)
    ax = axes[0, 0]
    lines = []
    if trace.true is not None:
        lines += ax.plot(steps, trace.true, color="tab:gray", lw=1.2, label="true reward")
        ax.set_ylabel("true reward")
        ax = ax.twinx()
    lines += ax.plot(steps, trace.learned, color="tab:blue", lw=1.2, label=f"learned reward ({trace.readout})")
    ax.set_ylabel("learned reward")
    rho = None if trace.true is None else spearman(trace.learned, trace.true)
    if rho is not None:
        title = f"{title}  (Spearman {rho:.3f})".strip()
    axes[0, 0].legend(lines, [ln.get_label() for ln in lines], loc="upper left", fontsize=8)
    axes[0, 0].set_title(title or f"episode {trace.episode}", fontsize=10)
    if trace.gates is not None:
        gx = axes[1, 0]
        gx.stackplot(steps, trace.gates.T, labels=[f"expert {k}" for k in range(trace.gates.shape[1])], alpha=0.85)
        gx.set_ylim(0, 1)
        gx.set_ylabel("routing weight g")
        gx.set_title("routing weights of the window ending at each step", fontsize=9, loc="right")
        gx.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8, ncol=trace.gates.shape[1], frameon=False)
    axes[-1, 0].set_xlabel(f"step of episode {trace.episode}")
    fig.tight_layout()
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=110)
    except OSError as exc:
        raise PrefMoEError(f"{path}: cannot write the plot ({exc})") from None
    finally:
        plt.close(fig)
    return path
