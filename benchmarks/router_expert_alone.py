"""How good is each PrefMoE expert on its own? Validation and task-reward accuracy of a trained gated model with
its router's gates, with uniform gates, and with each expert alone (one-hot gates), on the run's validation split.

It also prints the model's own label likelihood's accuracy (a mixture of the experts' comparisons where
`gate_mixes = likelihoods`), and for the validation pairs routed to each expert (argmax of the pair's mean gate)
their latent types and each expert's accuracy on them.

Issue 19 used it on the paper router's cpu-preset run: each expert alone predicted 51-72% of the validation labels
and one scored 43% against the task reward, while the routed mixture scored 76.1%, so the experts are co-adapted
summands of the mixture rather than rewards that stand alone.

    .venv/bin/python benchmarks/router_expert_alone.py RUN   # RUN: a `prefmoe run` folder (pool.safetensors, reward/)
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
import torch

from prefmoe.data.locate import load_dataset
from prefmoe.prefs.pool import TIE, PreferencePool
from prefmoe.training.batches import SegmentBank
from prefmoe.training.loss import pair_logits
from prefmoe.training.routing import pair_experts
from prefmoe.training.run import load_reward_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a `prefmoe run` folder holding pool.safetensors and reward/")
    root = parser.parse_args().run
    torch.set_num_threads(1)
    model, config = load_reward_model(f"{root}/reward")
    dataset = load_dataset(config["dataset"])
    pool = PreferencePool.load(f"{root}/pool.safetensors", dataset)
    _, val = pool.split(float(config["train_config"]["val_fraction"]), int(config["seed"]))
    bank = SegmentBank(dataset, val, "cpu")
    k = model.config.experts
    with torch.no_grad():
        b = bank.pairs(torch.arange(val.n_labels))
        own = model(b.observations, b.actions, b.timesteps, b.mask)
    routed = own.gates
    decided = val.label != TIE
    known = np.isfinite(val.gt_label) & (val.gt_label != TIE)

    def accuracy(gates: Callable[[int], torch.Tensor]) -> tuple[float, float]:
        with torch.no_grad():
            out = model(b.observations, b.actions, b.timesteps, b.mask, gates=gates(b.observations.shape[0]))
            z = pair_logits(out.score).numpy()
        return (float(np.mean((z[decided] > 0) == (val.label[decided] == 1))),
                float(np.mean((z[known] > 0) == (val.gt_label[known] == 1))))

    def show(name: str, gates: Callable[[int], torch.Tensor]) -> None:
        val_acc, task_acc = accuracy(gates)
        print(f"{name}: val {val_acc:.3f}  task {task_acc:.3f}")

    show("router gates   ", lambda n: routed)
    show("uniform gates  ", lambda n: torch.full((n, k), 1.0 / k))
    for e in range(k):
        one_hot = torch.nn.functional.one_hot(torch.tensor(e), k).float()
        show(f"expert {e} alone", lambda n, g=one_hot: g.expand(n, k))
    with torch.no_grad():
        z = model.pair_logits(own).numpy()  # the model's own label likelihood (a mixture where gates mix them)
    rho = own.expert_scores.numpy()  # (K, 2M)
    print(f"the model's likelihood: val {np.mean((z[decided] > 0) == (val.label[decided] == 1)):.3f}")
    m = val.n_labels
    pair_expert = pair_experts(torch.stack([routed[:m], routed[m:]], dim=1).numpy())  # (M,) as routing reads it
    types = val.annotator_type if val.annotator_type is not None else np.full(m, -1)
    for e in range(k):
        on = pair_expert == e
        if not on.any():
            continue
        kinds, counts = np.unique(types[on], return_counts=True)
        mix = ", ".join(f"type {t} {c}" for t, c in zip(kinds, counts, strict=True))
        right = [np.mean(((rho[j, m:] - rho[j, :m])[on & decided] > 0) == (val.label[on & decided] == 1))
                 for j in range(k)]
        print(f"pairs routed to expert {e}: {int(on.sum())} ({mix}); each expert's accuracy on them: "
              + " / ".join(f"{a:.3f}" for a in right))


if __name__ == "__main__":
    main()
