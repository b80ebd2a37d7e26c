"""RIME's denoising discriminator (Cheng et al. 2024) as a TrainerHook, adapted to a fixed preference pool.

At the start of every epoch the current ensemble scores every training pair (eval mode, no gradient):

    log p_bar_i = logsumexp_m log softmax([R_m(s0), R_m(s1)] * L_ref / T) - log M     (mean member probability)
    l_i         = - sum_c y_ic log p_bar_ic                                            (divergence from the label)
    tau_lo      = -ln(rho + 1e-8) + alpha * rho + min(beta_t * U, cap)                 (trust threshold)
    tau_up      = ln(1000)                                                             (flip threshold)

    D_f = {l_i > tau_up, label not a tie, flipping enabled}    trained with the label flipped, this epoch only
    D_t = {l_i < tau_lo} minus D_f                             trained with the pool's label
    the rest (tau_lo <= l_i <= tau_up, or above tau_up while flipping is off) is left out this epoch.

rho is an EMA (rate 0.1, start 0) of the largest l among the trusted pairs and U their variance (or standard
deviation), both from the previous epoch's trusted set: at epoch 1 rho = U = 0 and tau_lo = -ln(1e-8) ~ 18.4 trusts
every pair, as in RIME. beta_t decays linearly from 3.0 to 1.0 over the learning-rate warm-up span.

Corrections to RIME's public code:
- a tie (label 0.5) is never flipped (its flip is itself); a pair over tau_up is in D_f only, never also in D_t;
- no flipping during the first `no_flip_epochs` (default: the warm-up span), while the untrained ensemble's
  divergences say nothing about the labels;
- segment-length rescaling. A member's BT logit R_m(s1) - R_m(s0) is a sum over T per-step rewards in (-1, 1), so
  its scale (and with it l for a confidently contradicted label, which grows like |logit|) grows about linearly in
  T, while RIME tuned its thresholds (ln 1000, the cap 3.0, alpha) for 50-step segments. The discriminator
  therefore reads each member's logit times L_ref / T (L_ref = 50): the logit of the same per-step mean reward
  over a 50-step segment. The result is still a proper cross-entropy of a (tempered) probability, so tau_up keeps
  its meaning "the ensemble gives the label under 1/1000". Training itself uses the untempered logits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from prefmoe.atomic import write_json
from prefmoe.config_base import ConfigDict
from prefmoe.errors import PrefMoEError
from prefmoe.models.base import RewardModel
from prefmoe.models.ensemble import EnsembleOutput
from prefmoe.prefs.pool import PreferencePool
from prefmoe.training.batches import SegmentBank
from prefmoe.training.config import TrainConfig
from prefmoe.training.trainer import Trainer, TrainerHook, pair_outputs

UNCERTAINTIES = ("variance", "std")
ANNOTATORS_FILE = "rime_annotators.json"


@dataclass(frozen=True)
class RimeConfig(ConfigDict):
    alpha: float = 0.5
    """Weight of rho in the trust threshold."""
    beta_start: float = 3.0
    """beta at the first epoch; it decays linearly to `beta_end` over the warm-up span."""
    beta_end: float = 1.0
    """beta from the end of the warm-up span on."""
    rho_rate: float = 0.1
    """EMA rate of rho, the running largest divergence among trusted pairs (rho starts at 0)."""
    uncertainty: str = "variance"
    """U in the trust threshold: the `variance` of the trusted divergences (RIME's code) or their `std` (its paper)."""
    uncertainty_cap: float = 3.0
    """Upper bound of beta * U in the trust threshold."""
    flip_threshold: float = math.log(1000.0)
    """tau_up: pairs whose divergence exceeds it have their label flipped for the epoch."""
    reference_len: int = 50
    """L_ref: the segment length the thresholds are calibrated for (RIME's); logits are scaled by L_ref / T."""
    warmup_span: float | None = None
    """Epochs over which beta decays; None uses the training config's learning-rate warm-up (`warmup_epochs`)."""
    no_flip_epochs: float | None = None
    """Epochs without flipping at the start (flipping begins with the first epoch that starts after them); None uses
    the warm-up span, e.g. 3,000 epochs at the paper preset and 30% of the epochs at cpu and smoke."""

    choices: ClassVar[dict[str, Any]] = {"uncertainty": UNCERTAINTIES}

    def validate(self) -> None:
        for name in ("alpha", "beta_start", "beta_end", "uncertainty_cap", "warmup_span", "no_flip_epochs"):
            value = getattr(self, name)
            self.require(value is None or value >= 0, name, "at least 0")
        self.require(0 < self.rho_rate <= 1, "rho_rate", "in (0, 1]")
        self.require(self.flip_threshold > 0, "flip_threshold", "above 0")
        self.require(self.reference_len >= 1, "reference_len", "at least 1")


# ----------------------------------------------------------------------------- the discriminator's math
def ensemble_log_probs(member_logits: torch.Tensor) -> torch.Tensor:
    """(N, 2) log of the mean member probability of [first, second] from (M, N) logits R_m(s1) - R_m(s0)."""
    per_member = torch.stack([F.logsigmoid(-member_logits), F.logsigmoid(member_logits)], dim=-1)  # (M, N, 2)
    return torch.logsumexp(per_member, dim=0) - math.log(member_logits.shape[0])


def divergence(log_p: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """(N,) l_i = -sum_c y_ic log p_bar_ic, with y = [1 - label, label] (a tie is 0.5 / 0.5)."""
    y = torch.stack([1.0 - labels, labels], dim=-1).to(log_p.dtype)  # (N, 2)
    return -(y * log_p).sum(dim=-1)


def beta_at(epoch: int, span: float, config: RimeConfig) -> float:
    """beta_t: beta_start at epoch 1, linearly to beta_end at epoch 1 + span, constant after."""
    progress = 1.0 if span <= 0 else min(1.0, (epoch - 1) / span)
    return config.beta_start + (config.beta_end - config.beta_start) * progress


def trust_threshold(rho: float, uncertainty: float, beta: float, config: RimeConfig) -> float:
    """tau_lo = -ln(rho + 1e-8) + alpha * rho + min(beta * U, cap)."""
    return -math.log(rho + 1e-8) + config.alpha * rho + min(beta * uncertainty, config.uncertainty_cap)


@dataclass
class Selection:
    trusted: torch.Tensor  # (N,) bool: D_t, trained with the pool's label
    flipped: torch.Tensor  # (N,) bool: D_f, trained with the flipped label
    labels: torch.Tensor  # (N,) the labels to train on (flipped where `flipped`)


def select_pairs(losses: torch.Tensor, labels: torch.Tensor, tau_lo: float, tau_up: float, flipping: bool
                 ) -> Selection:
    """D_t and D_f of the module docstring; D_f takes precedence and never holds a tie."""
    flipped = (losses > tau_up) & (labels != 0.5) if flipping else torch.zeros_like(losses, dtype=torch.bool)
    trusted = (losses < tau_lo) & ~flipped
    return Selection(trusted=trusted, flipped=flipped, labels=torch.where(flipped, 1.0 - labels, labels))


# ----------------------------------------------------------------------------- the hook
class RimeFilter(TrainerHook):
    """Chooses each epoch's training pairs and labels with the discriminator; logs `rime/...` diagnostics.

    `pool` is the training split (row i is training label i), read for ground truth only: gt_label, corrupted,
    annotator and annotator_type, where present. The diagnostics of the last epoch are in `last_metrics` and are
    merged into the epoch's metrics row in `on_epoch_end`; per-annotator shares go to RUN/rime_annotators.json.

    Columns: rime/trust_ratio and rime/flip_ratio (|D_t| / N, |D_f| / N), rime/n_flipped, rime/tau_lo and
    rime/tau_up, rime/beta, rime/rho (the value tau_lo used), rime/uncertainty (U after this epoch's update),
    rime/flipping (0 during the no-flip span), rime/mean_divergence, and the ground-truth columns of
    `selection_quality`.
    """

    def __init__(self, config: RimeConfig | None = None, pool: PreferencePool | None = None) -> None:
        self.config = config or RimeConfig()
        self.pool = pool
        self.rho = 0.0
        self.uncertainty = 0.0
        self.last_metrics: dict[str, float] = {}
        self.last_selection: Selection | None = None
        # Per-annotator counts summed over the epochs with flipping on, for the annotator report.
        self.ann_epochs = 0
        self.ann_trusted: np.ndarray | None = None
        self.ann_flipped: np.ndarray | None = None

    # ----------------------------------------------------------------- schedule
    def warmup_span(self, train_config: TrainConfig) -> float:
        span = self.config.warmup_span
        return float(train_config.warmup_epochs if span is None else span)

    def flipping(self, epoch: int, train_config: TrainConfig) -> bool:
        """Flip only in epochs that begin after the no-flip span (epoch e begins once e - 1 epochs are done)."""
        no_flip = self.config.no_flip_epochs
        return epoch - 1 >= (self.warmup_span(train_config) if no_flip is None else no_flip)

    # ----------------------------------------------------------------- scoring
    @torch.no_grad()
    def divergences(self, model: RewardModel, bank: SegmentBank, labels: torch.Tensor, batch_size: int = 512
                    ) -> torch.Tensor:
        """(N,) l_i of every labeled pair of `bank` under the current model (a single model acts as M = 1)."""
        scale = self.config.reference_len / bank.segment_len
        logits = []
        for _, _, out in pair_outputs(model, bank, torch.arange(labels.shape[0]), batch_size):
            scores = out.member_scores if isinstance(out, EnsembleOutput) else None
            scores = out.score[None] if scores is None else scores  # (M, 2B)
            half = scores.shape[1] // 2
            logits.append((scores[:, half:] - scores[:, :half]).float().cpu() * scale)  # (M, B)
        if not logits:
            return torch.zeros(0)
        return divergence(ensemble_log_probs(torch.cat(logits, dim=1)), labels.float().cpu())

    # ----------------------------------------------------------------- hook
    def on_epoch_start(self, trainer: Trainer, epoch: int) -> tuple[torch.Tensor, torch.Tensor]:
        labels = trainer.train_labels.float().cpu()
        if self.pool is not None and self.pool.n_labels != labels.shape[0]:
            raise PrefMoEError(f"{self.pool.source}: the RIME filter's pool has {self.pool.n_labels} labels, the "
                               f"training split {labels.shape[0]}")
        losses = self.divergences(trainer.model, trainer.train_bank, labels, trainer.config.eval_batch_size)
        beta = beta_at(epoch, self.warmup_span(trainer.config), self.config)
        tau_lo = trust_threshold(self.rho, self.uncertainty, beta, self.config)
        flipping = self.flipping(epoch, trainer.config)
        sel = select_pairs(losses, labels, tau_lo, self.config.flip_threshold, flipping)
        rho_used = self.rho
        if sel.trusted.any():
            trusted_l = losses[sel.trusted].double()
            self.rho = (1.0 - self.config.rho_rate) * self.rho + self.config.rho_rate * float(trusted_l.max())
            var = float(trusted_l.var(unbiased=False))
            self.uncertainty = var if self.config.uncertainty == "variance" else math.sqrt(var)
        n = max(1, labels.shape[0])
        self.last_metrics = {
            "rime/trust_ratio": float(sel.trusted.sum()) / n,
            "rime/flip_ratio": float(sel.flipped.sum()) / n,
            "rime/n_flipped": float(sel.flipped.sum()),
            "rime/tau_lo": tau_lo,
            "rime/tau_up": self.config.flip_threshold,
            "rime/beta": beta,
            "rime/rho": rho_used,
            "rime/uncertainty": self.uncertainty,
            "rime/flipping": float(flipping),
            "rime/mean_divergence": float(losses.mean()) if losses.numel() else float("nan"),
            **selection_quality(sel, labels.numpy(), self.pool),
        }
        self.last_selection = sel
        if flipping:
            self._count_annotators(sel)
        rows = torch.nonzero(sel.trusted | sel.flipped).squeeze(1)
        return rows, sel.labels[rows]

    def on_epoch_end(self, trainer: Trainer, epoch: int, metrics: dict[str, float]) -> None:
        metrics.update(self.last_metrics)
        if trainer.run is not None and self.pool is not None and self.last_selection is not None:
            report = annotator_report(self.pool, self.last_selection, self.ann_trusted, self.ann_flipped,
                                      self.ann_epochs)
            if report is not None:
                write_json(trainer.run.path / ANNOTATORS_FILE, {"epoch": epoch, **report})

    def _count_annotators(self, sel: Selection) -> None:
        if self.pool is None or self.pool.annotator is None:
            return
        ann = self.pool.annotators()
        size = int(ann.max()) + 1 if ann.size and ann.max() >= 0 else 0
        known = ann >= 0
        trusted = np.bincount(ann[known & sel.trusted.numpy()], minlength=size)
        flipped = np.bincount(ann[known & sel.flipped.numpy()], minlength=size)
        self.ann_trusted = trusted if self.ann_trusted is None else self.ann_trusted + trusted
        self.ann_flipped = flipped if self.ann_flipped is None else self.ann_flipped + flipped
        self.ann_epochs += 1

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {"rho": self.rho, "uncertainty": self.uncertainty, "ann_epochs": self.ann_epochs}
        if self.ann_trusted is not None and self.ann_flipped is not None:
            state["ann_trusted"] = torch.as_tensor(self.ann_trusted)
            state["ann_flipped"] = torch.as_tensor(self.ann_flipped)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rho = float(state["rho"])
        self.uncertainty = float(state["uncertainty"])
        self.ann_epochs = int(state.get("ann_epochs", 0))
        if "ann_trusted" in state:
            self.ann_trusted = np.asarray(state["ann_trusted"], dtype=np.int64)
            self.ann_flipped = np.asarray(state["ann_flipped"], dtype=np.int64)


# ----------------------------------------------------------------------------- diagnostics against the truth
def selection_quality(sel: Selection, labels: np.ndarray, pool: PreferencePool | None) -> dict[str, float]:
    """Quality of D_t and D_f against the pool's ground truth, where it has one.

    A label is *correct* when it is not a tie and equals the teacher's non-tie gt_label; only such decided rows
    (label and gt both non-tie) enter the gt metrics:
    - rime/pool_precision: share of correct labels in the whole training split (the pool's own label accuracy);
    - rime/trusted_precision: share of correct labels in D_t;
    - rime/clean_excluded: share of the correct labels that are not in D_t (left out, or flipped);
    - rime/flip_accuracy: share of D_f whose pool label was wrong before flipping (so the flip made it correct);
    - rime/train_precision: share of correct labels among the labels trained on (D_t plus the flipped D_f).
    With `corrupted` flags (labels flipped by prefs.corruption): rime/trusted_uncorrupted, the share of D_t that
    is uncorrupted, and rime/corrupted_flipped, the share of corrupted labels that D_f flips back.
    """
    out: dict[str, float] = {}
    if pool is None:
        return out
    trusted, flipped = sel.trusted.numpy(), sel.flipped.numpy()
    if pool.gt_label is not None:
        gt = np.asarray(pool.gt_label, dtype=np.float64)
        decided = np.isfinite(gt) & (gt != 0.5) & (labels != 0.5)
        correct = decided & (labels == gt)
        trained_correct = decided & (sel.labels.numpy() == gt)
        used = trusted | flipped
        out["rime/pool_precision"] = _share(correct, decided)
        out["rime/trusted_precision"] = _share(correct, decided & trusted)
        out["rime/clean_excluded"] = _share(~trusted, correct)
        out["rime/flip_accuracy"] = _share(~correct, decided & flipped)
        out["rime/train_precision"] = _share(trained_correct, decided & used)
    if pool.corrupted is not None:
        corrupted = np.asarray(pool.corrupted, dtype=bool)
        out["rime/trusted_uncorrupted"] = _share(~corrupted, trusted)
        out["rime/corrupted_flipped"] = _share(flipped, corrupted)
    return out


def _share(hit: np.ndarray, among: np.ndarray) -> float:
    n = int(among.sum())
    return float((hit & among).sum()) / n if n else float("nan")


def annotator_report(pool: PreferencePool, sel: Selection, trusted_total: np.ndarray | None,
                     flipped_total: np.ndarray | None, epochs: int) -> dict[str, Any] | None:
    """Per annotator: labels, share trusted / flipped at the last epoch and on average over the flipping epochs."""
    if pool.annotator is None:
        return None
    ann = pool.annotators()
    types = pool.annotator_type
    rows = []
    for a in np.unique(ann[ann >= 0]):
        mine = ann == a
        n = int(mine.sum())
        entry: dict[str, Any] = {
            "annotator": int(a),
            "n_labels": n,
            "trusted": float(sel.trusted.numpy()[mine].mean()),
            "flipped": float(sel.flipped.numpy()[mine].mean()),
        }
        if types is not None:
            entry["type"] = int(np.asarray(types)[mine][0])
        if epochs and trusted_total is not None and flipped_total is not None and a < trusted_total.size:
            entry["trusted_mean"] = float(trusted_total[a]) / (n * epochs)
            entry["flipped_mean"] = float(flipped_total[a]) / (n * epochs)
        rows.append(entry)
    return {"flipping_epochs": epochs, "annotators": rows}


# ----------------------------------------------------------------------------- wiring
LABEL_FILTERS: dict[str, type[RimeFilter]] = {"rime": RimeFilter}


def label_filter_hooks(model: RewardModel, pool: PreferencePool | None = None, config: RimeConfig | None = None,
                       given: tuple[TrainerHook, ...] = ()) -> tuple[TrainerHook, ...]:
    """The hooks a model asks for through its `label_filter` attribute (none for most models).

    `pool` is the training split. A filter of the asked-for kind already among the caller's hooks `given` (one
    built by hand, to read its state) is not added twice.
    """
    name = model.label_filter
    if name is None:
        return ()
    if name not in LABEL_FILTERS:
        raise PrefMoEError(f"{type(model).__name__}: unknown label filter {name!r} (known: {', '.join(LABEL_FILTERS)})")
    kind = LABEL_FILTERS[name]
    if any(isinstance(h, kind) for h in given):
        return ()
    return (kind(config, pool),)


def model_train_config(model: type[RewardModel] | RewardModel, config: TrainConfig,
                       overrides: dict[str, Any] | None = None) -> TrainConfig:
    """`config` with the model's `train_defaults` applied, then the user's non-None `overrides` on top.

    A `warmup_fraction` default sets warmup_epochs = fraction * epochs (after the epochs override), unless the
    user gave warmup_epochs.
    """
    user = {k: v for k, v in (overrides or {}).items() if v is not None}
    defaults = dict(model.train_defaults)
    fraction = defaults.pop("warmup_fraction", None)
    resolved = config.replace(**defaults).replace(**user)
    if fraction is not None and "warmup_epochs" not in user:
        resolved = resolved.replace(warmup_epochs=float(fraction) * resolved.epochs)
    return resolved


def random_subset_precision(pool: PreferencePool, size: int, seed: int = 0) -> float:
    """Share of correct labels (as in `selection_quality`) in a random subset of `size` training labels."""
    rng = np.random.default_rng(seed)
    pick = np.zeros(pool.n_labels, dtype=bool)
    pick[rng.choice(pool.n_labels, size=min(size, pool.n_labels), replace=False)] = True
    labels = torch.as_tensor(np.asarray(pool.label, dtype=np.float32))
    sel = Selection(trusted=torch.as_tensor(pick), flipped=torch.zeros_like(torch.as_tensor(pick)), labels=labels)
    return selection_quality(sel, labels.numpy(), pool).get("rime/trusted_precision", float("nan"))

