"""The EM step on prefmoe-annotator's memberships: the posterior, the empty-expert rule, the per-annotator sums."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prefmoe.models.annotator import AnnotatorMixture
from prefmoe.training.batches import SegmentBank
from prefmoe.training.membership_em import MembershipEM, annotator_log_likelihoods, membership_hooks
from prefmoe.training.metrics import evaluate_reward_model
from prefmoe.training.run import train_reward_model
from prefmoe.training.run_dir import RunDir
from tests.models.model_fixtures import TINY
from tests.training.planted import two_groups

CONFIG = TINY.replace(annotators=4, experts=3, max_timestep=10)


def _model(ids=(2, 5, 7, 11), counts=(10, 10, 10, 10), config=CONFIG, seed: int = 0) -> AnnotatorMixture:
    torch.manual_seed(seed)
    model = AnnotatorMixture(config, 4, 2).eval()
    model.fit_annotators(np.repeat(np.array(ids), counts))
    return model


def test_the_em_step_sets_each_membership_to_its_posterior_under_the_population_prior() -> None:
    model = _model()
    log_lik = torch.tensor([[-5.0, -6.0, -9.0], [-7.0, -4.0, -8.0], [-9.0, -8.0, -3.0], [-4.0, -4.5, -9.0]])
    log_pi = torch.as_tensor(model.memberships()[2]).log()
    moves = model.em_step(log_lik)
    expected = (log_pi[None] + log_lik).softmax(dim=-1)
    assert moves == [] and np.allclose(model.memberships()[1], expected.numpy(), atol=1e-6)


def test_an_expert_left_empty_takes_the_annotator_its_own_expert_explains_worst_per_label() -> None:
    model = _model(counts=(10, 20, 10, 10))
    # every annotator prefers expert 0; per label that expert explains id 2 at -2, id 5 at -60 / 20 = -3, id 7 at
    # -3.5 and id 11 at -5: expert 1 takes id 11, the worst, then expert 2 the next worst, id 7
    log_lik = torch.tensor([[-20.0, -90.0, -90.0], [-60.0, -99.0, -99.0], [-35.0, -90.0, -90.0],
                            [-50.0, -90.0, -90.0]])
    moves = model.em_step(log_lik)
    assert moves == [(11, 1), (7, 2)]
    assert model.membership_logits.argmax(dim=-1).tolist() == [0, 0, 2, 1]


def test_the_empty_expert_rule_never_empties_another_expert() -> None:
    model = _model(ids=(2, 5, 7), counts=(10, 10, 10), config=CONFIG.replace(annotators=3, experts=4))
    log_lik = torch.tensor([[-1.0, -9.0, -9.0, -9.0], [-9.0, -1.0, -9.0, -9.0], [-9.0, -9.0, -1.0, -9.0]])
    assert model.em_step(log_lik) == []  # expert 3 stays empty: every other expert holds one annotator
    assert model.membership_logits.argmax(dim=-1).tolist() == [0, 1, 2]


def test_annotator_log_likelihoods_sum_each_annotators_labels_under_each_expert() -> None:
    ds, pool = two_groups(n_pairs=40, seg=10, n_annotators=4)
    pool.annotator[:3] = 99  # an annotator outside the table: left out
    model = _model(ids=(0, 1, 2, 3), counts=(10, 10, 10, 10), config=CONFIG.replace(annotator_rationality=True))
    with torch.no_grad():
        model.rationality_logits.copy_(torch.tensor([0.5, -0.5, 0.2, 0.0]))
    bank = SegmentBank(ds, pool)
    labels = torch.as_tensor(pool.label)
    total = annotator_log_likelihoods(model, bank, labels, batch_size=16)
    b = bank.pairs(torch.arange(pool.n_labels))
    per_label = model.expert_log_likelihoods(model(b.observations, b.actions, b.timesteps, b.mask), labels,
                                             b.annotators)
    for row, ann in enumerate((0, 1, 2, 3)):
        mine = torch.as_tensor(pool.annotator == ann)
        assert torch.allclose(total[row], per_label[mine].sum(dim=0), atol=1e-4)
    assert float(total.max()) < 0


def test_only_an_annotator_model_that_asks_for_em_gets_the_hook() -> None:
    assert membership_hooks(_model()) == ()
    hooks = membership_hooks(_model(config=CONFIG.replace(membership_em_start=2)))
    assert len(hooks) == 1 and isinstance(hooks[0], MembershipEM) and hooks[0].start == 2
    assert membership_hooks(_model(config=CONFIG.replace(membership_em_start=2)), given=hooks) == ()


def test_em_memberships_separate_the_planted_groups(tmp_path) -> None:
    # EM alone: every annotator of this pool labels with the same beta, so rationality has nothing to fit. With it
    # on (the model's default) a clean annotator's beta can fall to near 0 in the first epoch and stay there, its
    # membership then drifting to the prior: seeds 0-5 gave beta 0.03 and 0.10 with max q 0.90 and 0.80 (seed 3:
    # AMI 0.54), the weight of seed 0's annotator 5 landing on either side of the 0.9 threshold by CPU. EM alone:
    # AMI 1.0 and every max q 1.00 in 6 of 6 seeds (AMD EPYC Zen 2).
    torch.set_num_threads(1)
    ds, pool = two_groups(n_pairs=1200)
    train, test = pool.select(np.arange(600)), pool.select(np.arange(600, 1200))
    run = train_reward_model(ds, train, model="prefmoe-annotator", preset="smoke", out=tmp_path / "r", seed=0,
                             device="cpu", model_overrides={"experts": 2, "membership_em_start": 2,
                                                            "annotator_rationality": False},
                             train_overrides={"epochs": 10, "lr": 2e-3})
    changed = [row["em/changed"] for row in RunDir(run.path).metrics_rows()]
    assert changed[0] == "" or changed[0] == "nan"  # no E-step before epoch 2
    m = evaluate_reward_model(run.model, run.config, ds, test, n_shuffles=100)
    a = m["annotators"]
    assert a["ami_type"] == pytest.approx(1.0) and a["confident_share"] == 1.0
    assert m["val_accuracy"] > m["bayes_ceiling"] - 0.08
