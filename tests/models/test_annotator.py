import numpy as np
import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models.annotator import AnnotatorMixture
from prefmoe.models.base import pair_logits
from prefmoe.models.prefmmt import PrefMMT
from prefmoe.models.prefmoe import load_prefmmt_state
from prefmoe.training.loss import preference_loss
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments

ANN = TINY.replace(annotators=3)


def _model(config=ANN, ids=(4, 9, 17), seed: int = 0) -> AnnotatorMixture:
    torch.manual_seed(seed)
    model = AnnotatorMixture(config, OBS_DIM, ACT_DIM).eval()
    model.fit_annotators(np.repeat(np.array(ids), np.arange(1, len(ids) + 1)))  # id i has i + 1 labels
    return model


def test_k1_annotator_model_with_prefmmt_weights_matches_its_scores_likelihood_and_gradients() -> None:
    torch.manual_seed(0)
    mmt = PrefMMT(TINY, OBS_DIM, ACT_DIM)
    mmt.normalizer.mean.normal_()
    model = _model(ANN.replace(experts=1))
    load_prefmmt_state(model, mmt.state_dict(), keep=("membership_logits", "annotator_"))
    batch = segments(batch=6, length=8, pad_left=2)
    a, b = mmt(*batch), model(*batch)
    assert torch.allclose(a.score, b.score, atol=1e-5) and torch.allclose(a.rewards, b.rewards, atol=1e-5)
    labels = torch.tensor([1.0, 0.0, 0.5])
    annotators = torch.tensor([4, -1, 17])
    assert torch.allclose(model.pair_logits(b, annotators), pair_logits(a.score), atol=1e-5)
    preference_loss(a, labels).backward()
    preference_loss(b, labels, model.pair_logits(b, annotators)).backward()
    twins = dict(model.named_parameters())
    for name, p in mmt.named_parameters():
        twin = twins["experts." + name[len("inter."):] if name.startswith("inter.") else name]
        assert torch.allclose(p.grad, twin.grad[0] if name.startswith("inter.") else twin.grad, atol=1e-5), name


def test_pair_likelihood_is_the_annotators_membership_mixture_of_expert_sigmoids() -> None:
    model = _model()
    out = model(*segments(batch=6, length=8))
    annotators = torch.tensor([9, 4, 17])
    delta = out.expert_scores[:, 3:] - out.expert_scores[:, :3]  # (K, 3)
    q = model.membership_logits.softmax(dim=-1)[torch.tensor([1, 0, 2])]  # (3, K): ids 4, 9, 17 are rows 0, 1, 2
    p = (q * torch.sigmoid(delta.T)).sum(dim=-1)
    assert torch.allclose(torch.sigmoid(model.pair_logits(out, annotators)), p, atol=1e-6)


def test_unknown_and_unseen_annotators_are_predicted_with_the_label_weighted_population_mixture() -> None:
    model = _model()
    out = model(*segments(batch=4, length=8))
    _, q, pi = model.memberships()
    assert np.allclose(pi, (np.array([1, 2, 3])[:, None] * q).sum(0) / 6, atol=1e-6)
    delta = (out.expert_scores[:, 2:] - out.expert_scores[:, :2]).T  # (2, K)
    expected = (torch.as_tensor(pi) * torch.sigmoid(delta)).sum(-1)
    for ids in (torch.tensor([-1, -1]), torch.tensor([5, 100]), None):
        assert torch.allclose(torch.sigmoid(model.pair_logits(out, ids)), expected, atol=1e-6)


def test_the_default_reward_is_the_population_mixture_and_an_expert_can_be_chosen() -> None:
    model = _model()
    batch = segments(batch=3, length=8, pad_left=1)
    out = model(*batch)
    _, _, pi = model.memberships()
    assert model.reward_choices() == ("population", "majority", "expert-0", "expert-1", "expert-2")
    assert torch.allclose(out.score, torch.as_tensor(pi) @ out.expert_scores, atol=1e-5)
    model.choose_reward("expert-2")
    assert torch.allclose(model(*batch).score, out.expert_scores[2], atol=1e-5)
    model.choose_reward("expert-0")
    assert torch.allclose(model(*batch).score, out.expert_scores[0], atol=1e-5)
    assert torch.allclose(model.last_step_rewards(*batch), model(*batch).rewards[:, -1], atol=1e-5)
    with pytest.raises(PrefMoEError, match="expert-7"):
        model.choose_reward("expert-7")


def test_the_majority_reward_is_the_expert_of_the_largest_population_weight() -> None:
    model = _model(ids=(4, 9, 17))
    with torch.no_grad():  # annotators 4 and 9 on expert 1, 17 on expert 2; 9 holds the most labels
        model.membership_logits.copy_(torch.tensor([[0.0, 9.0, 0.0], [0.0, 9.0, 0.0], [0.0, 0.0, 9.0]]))
        model.annotator_counts.copy_(torch.tensor([10.0, 30.0, 25.0]))
    batch = segments(batch=3, length=8, pad_left=1)
    out = model(*batch)
    model.choose_reward("majority")
    assert int(np.argmax(model.memberships()[2])) == 1
    assert torch.allclose(model(*batch).score, out.expert_scores[1], atol=1e-5)
    with torch.no_grad():
        model.annotator_counts.copy_(torch.tensor([10.0, 10.0, 25.0]))  # now expert 2's annotator holds the most
    assert torch.allclose(model(*batch).score, out.expert_scores[2], atol=1e-5)


def test_the_annotator_index_map_is_part_of_the_state_dict() -> None:
    model = _model(ids=(4, 9, 17))
    twin = AnnotatorMixture(ANN, OBS_DIM, ACT_DIM)
    twin.load_state_dict(model.state_dict())
    assert twin.annotator_ids.tolist() == [4, 9, 17] and twin.annotator_counts.tolist() == [1.0, 2.0, 3.0]
    assert twin.slots(torch.tensor([17, 4, 5, -1, 30])).tolist() == [2, 0, -1, -1, -1]


def test_fitting_more_annotators_than_the_table_holds_raises() -> None:
    with pytest.raises(PrefMoEError, match="4 distinct annotators"):
        _model(ids=(1, 2, 3, 5))


def test_the_entropy_penalty_is_zero_for_one_hot_memberships_and_log_k_weighted_when_uniform() -> None:
    model = _model(ANN.replace(membership_entropy=0.5))
    with torch.no_grad():
        model.membership_logits.zero_()
    assert model(*segments()).aux_loss.item() == pytest.approx(0.5 * np.log(TINY.experts), rel=1e-5)
    with torch.no_grad():
        model.membership_logits.copy_(torch.eye(3) * 50)
    assert model(*segments()).aux_loss.item() == pytest.approx(0.0, abs=1e-6)


def test_membership_logits_get_their_own_learning_rate_scale_and_no_weight_decay() -> None:
    groups = _model(ANN.replace(membership_lr_scale=30.0)).optimizer_groups()
    assert groups[1]["params"][0].shape == (3, TINY.experts)
    assert groups[1]["lr_scale"] == 30.0 and groups[1]["weight_decay"] == 0.0
    assert sum(p.numel() for g in groups for p in g["params"]) == _model().n_parameters()


def test_rationality_scales_each_annotators_expert_log_odds_and_unknown_annotators_keep_beta_one() -> None:
    model = _model(ANN.replace(annotator_rationality=True))
    with torch.no_grad():
        model.rationality_logits.copy_(torch.tensor([0.3, -0.8, 1.1]))
    log_beta = model.log_rationalities().detach()
    assert float((model.annotator_counts * log_beta).sum()) == pytest.approx(0.0, abs=1e-6)  # weighted mean 0
    assert np.allclose(model.rationalities(), log_beta.exp().numpy())
    out = model(*segments(batch=8, length=8))
    annotators = torch.tensor([9, 4, 17, -1])
    delta = (out.expert_scores[:, 4:] - out.expert_scores[:, :4]).T  # (4, K)
    _, q, pi = model.memberships()
    rows = [1, 0, 2]  # ids 4, 9, 17 are rows 0, 1, 2
    beta = torch.cat([log_beta.exp()[rows], torch.ones(1)])  # the unknown annotator: beta 1, the population
    weights = torch.cat([torch.as_tensor(q)[rows], torch.as_tensor(pi)[None]])
    expected = (weights * torch.sigmoid(beta[:, None] * delta)).sum(dim=-1)
    assert torch.allclose(torch.sigmoid(model.pair_logits(out, annotators)), expected, atol=1e-6)
    assert not torch.allclose(model.pair_logits(out, annotators), _model().pair_logits(out, annotators))


def test_rationality_is_learned_with_the_memberships_and_absent_from_models_without_it() -> None:
    model = _model(ANN.replace(annotator_rationality=True, membership_lr_scale=30.0))
    groups = model.optimizer_groups()
    assert [p.shape for p in groups[1]["params"]] == [(3, TINY.experts), (3,)] and groups[1]["lr_scale"] == 30.0
    assert sum(p.numel() for g in groups for p in g["params"]) == model.n_parameters()
    plain = _model()
    assert "rationality_logits" not in plain.state_dict() and plain.rationalities() is None  # old checkpoints load
    assert "rationality_logits" in model.state_dict()
