"""EM steps on an annotator-aware model's memberships, as a TrainerHook (prefmoe-annotator, `membership_em_start`).

Gradient steps move the membership logits slowly and evenly: at the end of a cpu-preset run on the `types` crowd
an annotator whose labels one expert fits best (79% of them against 72-74% for the others) still held that expert
at 0.33 and another at 0.36, and the energy annotator stayed on the posture expert because no expert had learned
its criterion (docs/results/annotator-cpu). From epoch `membership_em_start` on, every epoch therefore starts with
an E-step: the current model (eval mode, no gradient) scores every training label under each expert alone, the
scores are summed per annotator, and `AnnotatorMixture.em_step` sets each annotator's membership to its posterior
(with k-means' rule for an expert left empty). The epoch's gradient steps are then the M-step. The hook keeps no
state of its own: the memberships are model parameters, so a resumed run repeats the same steps.
"""

from __future__ import annotations

import torch

from prefmoe.models.base import RewardModel
from prefmoe.training.batches import SegmentBank
from prefmoe.training.trainer import Trainer, TrainerHook, pair_outputs


@torch.no_grad()
def annotator_log_likelihoods(model: RewardModel, bank: SegmentBank, labels: torch.Tensor,
                              batch_size: int = 512) -> torch.Tensor:
    """(A, K) the summed log-likelihood of each membership row's labels under each expert alone (eval mode);
    labels of an annotator outside the table are left out."""
    total = torch.zeros(model.annotator_ids.numel() + 1, model.config.experts, device=bank.device)  # last: outside
    for rows, b, out in pair_outputs(model, bank, torch.arange(labels.shape[0]), batch_size):
        slot = model.slots(b.annotators)
        total.index_add_(0, torch.where(slot >= 0, slot, total.shape[0] - 1),
                         model.expert_log_likelihoods(out, labels[rows.to(labels.device)], b.annotators))
    return total[:-1]


METRICS = ("em/changed", "em/empty_moves", "em/log_lik")
"""Per epoch: annotators whose argmax expert the E-step changed, moves of the empty-expert rule, and the training
labels' mean log-likelihood under their annotators' chosen experts (NaN before the first E-step, so that the
metrics file, whose header the first epoch fixes, has the columns)."""


class MembershipEM(TrainerHook):
    """An E-step on the memberships at the start of every epoch from `start` on."""

    def __init__(self, start: int) -> None:
        self.start = start
        self.last: dict[str, float] = dict.fromkeys(METRICS, float("nan"))

    def on_epoch_start(self, trainer: Trainer, epoch: int) -> None:
        self.last = dict.fromkeys(METRICS, float("nan"))
        if epoch < self.start:
            return None
        model = trainer.model
        log_lik = annotator_log_likelihoods(model, trainer.train_bank, trainer.train_labels,
                                            trainer.config.eval_batch_size)
        before = model.membership_logits.argmax(dim=-1)
        moves = model.em_step(log_lik)
        after = model.membership_logits.argmax(dim=-1)
        n = max(1, trainer.train_labels.shape[0])
        self.last = dict(zip(METRICS, (float((before != after).sum()), float(len(moves)),
                                       float(log_lik.gather(1, after[:, None]).sum()) / n), strict=True))
        return None

    def on_epoch_end(self, trainer: Trainer, epoch: int, metrics: dict[str, float]) -> None:
        metrics.update(self.last)


def membership_hooks(model: RewardModel, given: tuple[TrainerHook, ...] = ()) -> tuple[TrainerHook, ...]:
    """The EM hook of a model that asks for it (`membership_em_start` >= 1), unless the caller's hooks hold one."""
    start = model.config.membership_em_start
    if not model.uses_annotators or start < 1 or any(isinstance(h, MembershipEM) for h in given):
        return ()
    return (MembershipEM(start),)
