"""The one trainer for every reward model: Bradley-Terry on pair batches, AdamW + cosine, best-on-validation, resume.

Model-specific behaviour enters through the hooks of prefmoe.models.base.RewardModel, never through the model's
name: its `preference_loss(output, labels, annotators)` is the objective (by default the cross-entropy of
`pair_logits` plus the RewardOutput's `aux_loss`, PrefMoE's load balance; an ensemble sums its members' losses),
its `pair_logits(output, annotators)` is the label likelihood the accuracies read (a mixture over the labeling
annotator's experts for prefmoe-annotator), its `optimizer_groups` may scale some parameters' learning rate, and
its `shuffles` / `forward_blocks` give each ensemble member its own shuffle of the pairs.
Per-epoch behaviour (a label set filtered each epoch, as in
RIME) enters through `TrainerHook`s.
"""

from __future__ import annotations

import contextlib
import functools
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models.base import RewardModel, RewardOutput
from prefmoe.training.batches import SegmentBank, SegmentBatch
from prefmoe.training.config import TrainConfig
from prefmoe.training.loss import pair_logits
from prefmoe.training.router_diagnostics import gradient_norms, router_diagnostics, with_ratio
from prefmoe.training.routing import routing_mutual_information
from prefmoe.training.run_dir import RunDir


class TrainerHook:
    """Per-epoch extension points; the defaults change nothing.

    `on_epoch_start` may return (rows, labels): the training-pool rows (n,) long and their (n,) float labels to
    train on this epoch instead of all rows with their pool labels. `on_epoch_end` sees the epoch's metrics row
    before it is written (and before the epoch's checkpoint) and may add entries to it; an exception raised there
    leaves the run resumable from the previous checkpoint. A hook with state it must resume with returns
    it from `state_dict` (tensors, numbers, strings, lists, dicts) and takes it back in `load_state_dict`.
    A label filter (RIME) scores the training labels with
    `evaluate_pairs(trainer.model, trainer.train_bank, trainer.train_labels).logits` and keeps the rows it trusts.
    """

    def on_epoch_start(self, trainer: Trainer, epoch: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        return None

    def on_epoch_end(self, trainer: Trainer, epoch: int, metrics: dict[str, float]) -> None:
        return None

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        return None


@dataclass
class PairEval:
    """Scores of a pair set under the model (eval mode), with the BT loss and accuracy on non-tie labels."""

    loss: float
    accuracy: float  # on labels != 0.5; NaN when every label is a tie
    logits: np.ndarray  # (M,) the model's log-odds of each label (pair_logits, with the label's annotator)
    gates: np.ndarray | None  # (M, 2, K) routing weights of each label's two segments
    score_logits: np.ndarray | None = None  # (M,) score(second) - score(first): the relabeling reward's preference
    expert_scores: np.ndarray | None = None  # (M, 2, K) every expert's score rho_k of each label's two segments
    contexts: np.ndarray | None = None  # (M, 2, d_r) the router's context c(sigma) of each label's two segments

    def router_diagnostics(self) -> dict[str, float | None]:
        """router_diagnostics over every segment of the evaluated pairs (a segment in two pairs counts twice);
        {} for a model without gates."""
        if self.gates is None:
            return {}

        def segments(x: np.ndarray | None) -> np.ndarray | None:
            return None if x is None else x.reshape(x.shape[0] * x.shape[1], x.shape[-1])  # (2M, .)

        return router_diagnostics(segments(self.gates), segments(self.contexts), segments(self.expert_scores))


def lr_at(step: int, total_steps: int, warmup_steps: int, config: TrainConfig) -> float:
    """Linear warm-up to the peak, then cosine decay to `min_lr_ratio * lr` at `total_steps`."""
    if warmup_steps > 0 and step < warmup_steps:
        return config.lr * (step + 1) / warmup_steps
    progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
    cosine = 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))
    return config.lr * (config.min_lr_ratio + (1.0 - config.min_lr_ratio) * cosine)


def autocast_context(precision: str, device: torch.device) -> contextlib.AbstractContextManager[Any]:
    """bf16: autocast to bfloat16 on the device (CPU: AMX / AVX-512 BF16 matmuls); fp32: no change."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def training_step(forward: Callable[..., RewardOutput], optimizer: torch.optim.Optimizer, batch: SegmentBatch,
                  labels: torch.Tensor, loss_fn: Callable[[RewardOutput, torch.Tensor], torch.Tensor],
                  grad_clip: float = 0.0, precision: str = "fp32") -> tuple[RewardOutput, torch.Tensor]:
    """One optimizer step of `forward` (a model, or a bound method of one) on a pair batch; -> (output, loss).

    With precision bf16 only the forward and the loss run under autocast; the weights, their gradients and AdamW's
    state stay fp32 (bf16 has fp32's exponent range, so no loss scaling is needed). Clipping covers the parameters
    the optimizer steps.
    """
    with autocast_context(precision, batch.observations.device):
        out = forward(batch.observations, batch.actions, batch.timesteps, batch.mask)
        loss = loss_fn(out, labels)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip > 0:
        torch.nn.utils.clip_grad_norm_([p for g in optimizer.param_groups for p in g["params"]], grad_clip)
    optimizer.step()
    return out, loss


def pair_outputs(model: RewardModel, bank: SegmentBank, rows: torch.Tensor, batch_size: int = 512
                 ) -> Iterator[tuple[torch.Tensor, SegmentBatch, RewardOutput]]:
    """(rows, pairs, output) of the labeled pairs `rows` of `bank`, `batch_size` at a time, the model in eval mode;
    its training mode is restored once the batches are done. Gradient mode is the caller's."""
    was_training = model.training
    model.eval()
    try:
        for i in range(0, rows.shape[0], batch_size):
            take = rows[i:i + batch_size]
            b = bank.pairs(take)
            yield take, b, model(b.observations, b.actions, b.timesteps, b.mask)
    finally:
        model.train(was_training)


@torch.no_grad()
def evaluate_pairs(model: RewardModel, bank: SegmentBank, labels: torch.Tensor, batch_size: int = 512,
                   rows: torch.Tensor | None = None) -> PairEval:
    """BT loss (without auxiliary terms) and non-tie accuracy of `model` on the labels at `rows` of `bank`,
    each label predicted with its annotator (the pair_logits of the model)."""
    rows = torch.arange(labels.shape[0]) if rows is None else rows
    logits, score_logits = [], []
    per_pair: dict[str, list[torch.Tensor]] = {"gates": [], "expert_scores": [], "contexts": []}
    for _, b, out in pair_outputs(model, bank, rows, batch_size):
        logits.append(model.pair_logits(out, b.annotators).float().cpu())
        score_logits.append(pair_logits(out.score).float().cpu())
        if out.gates is not None:
            segment_first = {"gates": out.gates, "contexts": out.context,
                             "expert_scores": None if out.expert_scores is None else out.expert_scores.T}
            for key, x in segment_first.items():  # (2B, .) -> (B, 2, .)
                if x is not None:
                    n = x.shape[0] // 2
                    per_pair[key].append(torch.stack([x[:n], x[n:]], dim=1).float().cpu())
    stacked = {k: torch.cat(v).numpy() if v else None for k, v in per_pair.items()}
    z = torch.cat(logits) if logits else torch.zeros(0)
    zs = torch.cat(score_logits).numpy() if score_logits else np.zeros(0, np.float32)
    y = labels[rows].float().cpu()
    loss = float(torch.nn.functional.binary_cross_entropy_with_logits(z, y)) if z.numel() else float("nan")
    decided = y != 0.5
    acc = float(((z[decided] > 0).float() == y[decided]).float().mean()) if decided.any() else float("nan")
    return PairEval(loss=loss, accuracy=acc, logits=z.numpy(), gates=stacked["gates"], score_logits=zs,
                    expert_scores=stacked["expert_scores"], contexts=stacked["contexts"])


class Trainer:
    """Fits `model` on the labels of `train_bank`, selects on `val_bank`, and writes to `run` when given."""

    def __init__(self, model: RewardModel, config: TrainConfig, train_bank: SegmentBank, train_labels: torch.Tensor,
                 val_bank: SegmentBank, val_labels: torch.Tensor, seed: int = 0, run: RunDir | None = None,
                 hooks: tuple[TrainerHook, ...] = (), progress: bool = False,
                 tensorboard: Any | None = None) -> None:
        self.model = model
        self.config = config
        self.train_bank, self.val_bank = train_bank, val_bank
        self.train_labels = train_labels.float().to(train_bank.device)  # (M_train,)
        self.val_labels = val_labels.float().to(val_bank.device)  # (M_val,)
        self.run = run
        self.hooks = hooks
        self.progress = progress
        self.tensorboard = tensorboard
        self.device = train_bank.device
        self.optimizer = torch.optim.AdamW(model.optimizer_groups(), lr=config.lr, weight_decay=config.weight_decay)
        self.steps_per_epoch = math.ceil(self.train_labels.shape[0] / config.batch_size)
        self.total_steps = self.steps_per_epoch * config.epochs
        self.warmup_steps = int(round(config.warmup_epochs * self.steps_per_epoch))
        # Shuffling has its own generator; dropout draws from torch's global RNG. Both are checkpointed.
        self.shuffle_rng = torch.Generator().manual_seed(seed)
        self.epoch = 0  # epochs completed
        self.step = 0
        self.best_val_loss = float("inf")
        self.best_epoch = 0
        self.best_val_accuracy = float("nan")
        self.epochs_since_best = 0
        self.stopped_early = False
        self.wall_s = 0.0  # training time over all sessions of the run

    # ----------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        rng: dict[str, Any] = {"torch": torch.get_rng_state(), "shuffle": self.shuffle_rng.get_state()}
        if torch.cuda.is_available():
            rng["cuda"] = list(torch.cuda.get_rng_state_all())
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": rng,
            "hooks": [h.state_dict() for h in self.hooks],
            "counters": {"epoch": self.epoch, "step": self.step, "best_val_loss": self.best_val_loss,
                         "best_epoch": self.best_epoch, "best_val_accuracy": self.best_val_accuracy,
                         "epochs_since_best": self.epochs_since_best,
                         "stopped_early": self.stopped_early, "wall_s": self.wall_s},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["rng"]["torch"])
        self.shuffle_rng.set_state(state["rng"]["shuffle"])
        if "cuda" in state["rng"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])
        for hook, hs in zip(self.hooks, state.get("hooks", []), strict=False):
            hook.load_state_dict(hs)
        c = state["counters"]
        self.epoch, self.step = int(c["epoch"]), int(c["step"])
        self.best_val_loss, self.best_epoch = float(c["best_val_loss"]), int(c["best_epoch"])
        self.epochs_since_best, self.stopped_early = int(c["epochs_since_best"]), bool(c["stopped_early"])
        self.wall_s, self.best_val_accuracy = float(c["wall_s"]), float(c["best_val_accuracy"])

    def resume(self) -> bool:
        """Continue from the run's last checkpoint if it has one; metrics rows it has not seen are dropped."""
        if self.run is None:
            return False
        if not self.run.has_last():
            self.run.truncate_metrics(0)  # rows of a first session killed before its first checkpoint
            return False
        state, _ = self.run.load_last()
        self.load_state_dict(state)
        self.run.truncate_metrics(self.epoch)
        return True

    @property
    def done(self) -> bool:
        return self.stopped_early or self.epoch >= self.config.epochs

    # ----------------------------------------------------------------- training
    def objective(self, output: RewardOutput, labels: torch.Tensor, annotators: torch.Tensor | None = None
                  ) -> torch.Tensor:
        """The loss of one batch: the model's `preference_loss` (each label with its annotator)."""
        return self.model.preference_loss(output, labels, annotators)

    def train_epoch(self, rows: torch.Tensor, labels: torch.Tensor) -> dict[str, float]:
        """One pass over `rows` of the training bank with `labels`; returns train metrics."""
        self.model.train()
        n = rows.shape[0]
        # An ensemble whose members each draw their own shuffle asks for `shuffles` permutations; its
        # forward_blocks then scores the S mini-batches of a step in one pass, member m on block m.
        shuffles = self.model.shuffles
        perms = torch.stack([torch.randperm(n, generator=self.shuffle_rng) for _ in range(shuffles)])  # (S, n)
        forward = self.model.forward_blocks if shuffles > 1 else self.model
        total_loss = total_aux = 0.0
        correct = decided = 0
        groups = self.model.gradient_groups()
        grad_sums: dict[str, float] = {}
        for i in range(0, n, self.config.batch_size):
            take = perms[:, i:i + self.config.batch_size].reshape(-1)  # (S*B,), block-major
            batch_rows = rows[take].to(self.device)
            y = labels[take].to(self.device)  # (S*B,)
            lr = lr_at(self.step, self.total_steps, self.warmup_steps, self.config)
            for group in self.optimizer.param_groups:
                group["lr"] = lr * group.get("lr_scale", 1.0)
            b = self.train_bank.pairs(batch_rows)
            loss_fn = functools.partial(self.objective, annotators=b.annotators)
            out, loss = training_step(forward, self.optimizer, b, y, loss_fn, self.config.grad_clip,
                                      self.config.precision)
            self.step += 1
            if groups:
                for name, norm in gradient_norms(groups).items():
                    grad_sums[name] = grad_sums.get(name, 0.0) + norm
            with torch.no_grad():
                k = take.shape[0] // shuffles  # pairs of the step (each member's block has k)
                total_loss += float(loss) * k
                total_aux += float(out.aux_loss) * k
                z = self.model.pair_logits(out, b.annotators)
                mask = y != 0.5
                correct += int(((z[mask] > 0).float() == y[mask]).sum())
                decided += int(mask.sum())
        steps = math.ceil(n / self.config.batch_size)
        grads = with_ratio({k: v / max(1, steps) for k, v in grad_sums.items()}) if grad_sums else {}
        return {
            "train/loss": total_loss / max(1, n),
            "train/aux_loss": total_aux / max(1, n),
            "train/accuracy": correct / decided if decided else float("nan"),
            **{f"grad/{k}": (float("nan") if v is None else v) for k, v in grads.items()},
        }

    def fit(self) -> dict[str, Any]:
        """Train the remaining epochs (all of them unless resumed); returns the summary."""
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.config.epochs, initial=self.epoch, desc="reward", unit="epoch", file=sys.stderr,
                       dynamic_ncols=True)
        try:
            while not self.done:
                epoch = self.epoch + 1
                rows, labels = torch.arange(self.train_labels.shape[0]), self.train_labels.cpu()
                for hook in self.hooks:
                    chosen = hook.on_epoch_start(self, epoch)
                    if chosen is not None:
                        rows, labels = chosen[0].long().cpu(), chosen[1].float().cpu()
                t0 = time.perf_counter()
                metrics: dict[str, float] = {"epoch": epoch, "step": self.step}
                metrics.update(self.train_epoch(rows, labels))
                if not math.isfinite(metrics["train/loss"]):
                    raise PrefMoEError(f"training diverged: loss {metrics['train/loss']} in epoch {epoch} "
                                       f"(lr {self.config.lr}); lower the learning rate")
                metrics["step"] = self.step
                train_s = time.perf_counter() - t0
                val = evaluate_pairs(self.model, self.val_bank, self.val_labels, self.config.eval_batch_size)
                metrics.update({"val/loss": val.loss, "val/accuracy": val.accuracy})
                metrics.update(router_metrics(val))
                metrics["charts/lr"] = float(self.optimizer.param_groups[0]["lr"])
                metrics["charts/pairs_per_s"] = rows.shape[0] / max(train_s, 1e-9)
                metrics["charts/epoch_s"] = time.perf_counter() - t0
                self.wall_s += metrics["charts/epoch_s"]
                for hook in self.hooks:
                    hook.on_epoch_end(self, epoch, metrics)
                self._end_epoch(epoch, val.loss, metrics)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{metrics['train/loss']:.4f}", val=f"{val.loss:.4f}",
                                    acc=f"{val.accuracy:.3f}")
        finally:
            if bar is not None:
                bar.close()
        summary = self.summary()
        if self.run is not None:
            self.run.write_summary(summary)
        return summary

    def _end_epoch(self, epoch: int, val_loss: float, metrics: dict[str, float]) -> None:
        self.epoch = epoch
        improved = val_loss < self.best_val_loss
        if improved:
            self.best_val_loss, self.best_epoch, self.epochs_since_best = val_loss, epoch, 0
            self.best_val_accuracy = metrics["val/accuracy"]
            if self.run is not None:
                self.run.save_best({"model": self.model.state_dict()},
                                   {"epoch": epoch, "val_loss": val_loss, "val_accuracy": metrics["val/accuracy"]})
        else:
            self.epochs_since_best += 1
        if self.config.early_stopping and self.epochs_since_best >= self.config.early_stopping:
            self.stopped_early = True
        metrics["val/best_loss"] = self.best_val_loss
        if self.run is not None:
            # The row first: a kill between the two leaves a row past the checkpoint, which resume drops.
            self.run.append_metrics(metrics)
            if self.done or epoch % self.config.checkpoint_every == 0:
                self.run.save_last(self.state_dict(), {"epoch": epoch, "step": self.step, "wall_s": self.wall_s})
        if self.tensorboard is not None:
            for key, value in metrics.items():
                if key not in ("epoch", "step"):
                    self.tensorboard.add_scalar(key, value, epoch)
            self.tensorboard.flush()

    def summary(self) -> dict[str, Any]:
        return {
            "finished": self.done,
            "epochs_completed": self.epoch,
            "steps": self.step,
            "stopped_early": self.stopped_early,
            "best_epoch": self.best_epoch,
            "best_val_loss": _finite(self.best_val_loss),
            "best_val_accuracy": _finite(self.best_val_accuracy),
            "n_train_labels": int(self.train_labels.shape[0]),
            "n_val_labels": int(self.val_labels.shape[0]),
            "n_parameters": sum(p.numel() for p in self.model.parameters()),
            "train_wall_s": self.wall_s,
        }


def router_metrics(val: PairEval) -> dict[str, float]:
    """The validation pairs' routing mutual information and router diagnostics as `router/` metrics (NaN where
    undefined); {} for a model without gates."""
    if val.gates is None:
        return {}
    k = val.gates.shape[-1]
    diag = {"mutual_information": routing_mutual_information(val.gates.reshape(-1, k)),
            **val.router_diagnostics()}
    return {f"router/{k}": (float("nan") if v is None else float(v)) for k, v in diag.items()}


def _finite(value: float) -> float | None:
    """JSON has no NaN or infinity: an undefined metric (every validation label a tie) is null."""
    return value if math.isfinite(value) else None
