"""Evaluation of a trained reward model on a preference pool (`prefmoe reward eval`).

- `val_loss`, `val_accuracy`: BT loss on all evaluated labels and accuracy on the non-tie ones; beside them the
  `bayes_ceiling` of the same evaluated labels (the accuracy the best possible model can expect given the crowd's
  randomness), `bayes_ceiling_ci95` (the range that model's own accuracy falls in on these `bayes_ceiling_n` labels
  with 95% probability: a small validation split can beat the expectation by chance) and `bayes_ceiling_n`.
- `gt_accuracy`: accuracy against the task-reward teacher's label, on pairs where that label is not a tie.
- `return_spearman`: rank correlation (`spearman`) between the model's score and the true return of each distinct
  evaluated segment (held out from training when the pool is the run's own).
- `routing` (models with gates): see routing.routing_report, plus the router diagnostics of
  router_diagnostics (context spread, gate entropies, expert correlation and spread over the evaluated pairs'
  segments) and `gradient_norms`: the gradient norm of the router, the experts and the backbone for the training
  objective on the evaluated labels (eval mode), with `router_to_experts`.
- `annotators` (annotator-aware models; `val_accuracy` then predicts each label with its annotator's membership):
  routing.membership_report (AMI of argmax membership with latent type per annotator, confident share, experts'
  annotators), `population_accuracy` (every label predicted with the population mixture, as for an unknown
  annotator), `by_type` (accuracy with each label's annotator and the Bayes ceiling per latent type), and per
  relabeling reward (`rewards`) its task-reward accuracy and return Spearman; `gt_accuracy` and
  `return_spearman` above are the model's default reward's.
When the pool is the one the run trained on, only its validation split (the run's seed) is evaluated.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from scipy.stats import spearmanr

from prefmoe.data.dataset import OfflineDataset
from prefmoe.models.base import RewardModel
from prefmoe.prefs.crowd import identifiable_groups, type_agreement
from prefmoe.prefs.pool import TIE, PreferencePool
from prefmoe.prefs.stats import pool_stats
from prefmoe.training.batches import SegmentBank
from prefmoe.training.router_diagnostics import evaluation_gradient_norms, with_ratio
from prefmoe.training.routing import annotator_types, membership_report, routing_report
from prefmoe.training.run import pool_fingerprint
from prefmoe.training.trainer import evaluate_pairs


@torch.no_grad()
def segment_scores(model: RewardModel, bank: SegmentBank, batch_size: int = 1024) -> np.ndarray:
    """(U,) the model's score of every segment of `bank`."""
    model.eval()
    out = []
    for i in range(0, bank.starts.shape[0], batch_size):
        b = bank.segments(torch.arange(i, min(i + batch_size, bank.starts.shape[0]), device=bank.device))
        out.append(model(b.observations, b.actions, b.timesteps, b.mask).score.float().cpu())
    return torch.cat(out).numpy().astype(np.float64) if out else np.zeros(0)


def gt_accuracy(logits: np.ndarray, gt_label: np.ndarray | None) -> tuple[float | None, int]:
    """(accuracy, n) of sign(logits) against the ground-truth labels that exist and are not ties."""
    if gt_label is None:
        return None, 0
    gt = np.asarray(gt_label, dtype=np.float64)
    keep = np.isfinite(gt) & (gt != TIE)
    if not keep.any():
        return None, 0
    return float(np.mean((logits[keep] > 0) == (gt[keep] == 1.0))), int(keep.sum())


def evaluate_reward_model(model: RewardModel, config: dict[str, Any], dataset: OfflineDataset, pool: PreferencePool,
                          n_shuffles: int = 200, batch_size: int = 512, seed: int = 0) -> dict[str, Any]:
    """All metrics of module docstring, JSON-ready (None where the pool lacks the truth a metric needs)."""
    own = pool_fingerprint(pool) == config.get("pool_fingerprint")
    whole = pool
    if own:
        _, pool = pool.split(float(config["train_config"]["val_fraction"]), int(config["seed"]))
    device = next(model.parameters()).device
    bank = SegmentBank(dataset, pool, device)
    labels = torch.as_tensor(pool.label, dtype=torch.float32)
    pe = evaluate_pairs(model, bank, labels, batch_size)
    gt_acc, n_gt = gt_accuracy(pe.score_logits, pool.gt_label)
    rho = spearman(segment_scores(model, bank, batch_size), bank.returns)
    stats = pool_stats(pool)
    result: dict[str, Any] = {
        "model": config.get("model"),
        "pool": pool.source,
        "split": "validation" if own else "all",
        "n_labels": pool.n_labels,
        "n_non_tie": int(np.sum(pool.label != TIE)),
        "val_loss": _num(pe.loss),
        "val_accuracy": _num(pe.accuracy),
        "bayes_ceiling": _num(stats["bayes_ceiling"]),
        "bayes_ceiling_ci95": stats["bayes_ceiling_ci95"],
        "bayes_ceiling_n": stats["bayes_ceiling_n"],
        "gt_accuracy": gt_acc,
        "n_gt": n_gt,
        "return_spearman": rho,
        "n_segments": int(bank.starts.shape[0]),
        "routing": None,
    }
    if pe.gates is not None:
        truths = {"type": pool.annotator_type, "annotator": pool.annotator, "corrupted": pool.corrupted}
        result["routing"] = routing_report(pe.gates, truths, n_shuffles=n_shuffles, seed=seed)
        result["routing"].update(pe.router_diagnostics())
        grads = evaluation_gradient_norms(model, bank, labels, batch_size)
        result["routing"]["gradient_norms"] = None if grads is None else with_ratio(grads)
    held = model.memberships()
    if held is not None:
        ids, q, pi = held
        types = annotator_types(ids, whole.annotator, whole.annotator_type)
        groups = None
        if whole.metadata.get("crowd"):  # a simulated pool: which of its types the labels can tell apart
            groups = identifiable_groups(type_agreement(whole, dataset))
        report = membership_report(ids, q, pi, types, n_shuffles, seed, groups=groups,
                                   rationality=model.rationalities())
        report["population_accuracy"] = _num(evaluate_pairs(model, bank.without_annotators(), labels,
                                                            batch_size).accuracy)
        report["by_type"] = accuracy_by_type(pe.logits, pool)
        report["rewards"] = reward_choice_metrics(model, bank, pool.gt_label, batch_size)
        result["annotators"] = report
    return result


def accuracy_by_type(logits: np.ndarray, pool: PreferencePool) -> dict[str, dict[str, Any]]:
    """Per latent type: non-tie labels, accuracy of sign(logits) and the Bayes ceiling on them (None unknown)."""
    if pool.annotator_type is None:
        return {}
    decided = pool.label != TIE
    p = None if pool.p_second is None else pool.p_second.astype(np.float64)
    out: dict[str, dict[str, Any]] = {}
    for t in np.unique(pool.annotator_type[pool.annotator_type >= 0]):
        rows = decided & (pool.annotator_type == t)
        ceiling = None
        if p is not None and np.isfinite(p[rows]).any():
            ceiling = float(np.nanmean(np.maximum(p[rows], 1.0 - p[rows])))
        accuracy = float(np.mean((logits[rows] > 0) == (pool.label[rows] == 1.0))) if rows.any() else None
        out[str(int(t))] = {"n": int(rows.sum()), "accuracy": accuracy, "bayes_ceiling": ceiling}
    return out


def spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman rank correlation (segment scores with true returns, relabeled with true rewards), None where
    undefined: fewer than 3 values, or one side constant."""
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(spearmanr(a, b).statistic)


def reward_choice_metrics(model: RewardModel, bank: SegmentBank, gt_label: np.ndarray | None,
                          batch_size: int = 512) -> dict[str, dict[str, Any]]:
    """Per reward the model can relabel with: task-reward accuracy of its pair preferences and return Spearman."""
    out: dict[str, dict[str, Any]] = {}
    chosen = model.reward_choice
    try:
        for name in model.reward_choices():
            model.choose_reward(name)
            scores = segment_scores(model, bank, batch_size)
            logits = scores[bank.second.cpu().numpy()] - scores[bank.first.cpu().numpy()]
            acc, n = gt_accuracy(logits, gt_label)
            out[name] = {"gt_accuracy": acc, "n_gt": n, "return_spearman": spearman(scores, bank.returns)}
    finally:
        if chosen is not None:
            model.choose_reward(chosen)
    return out


def _num(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return None if math.isnan(value) else value
