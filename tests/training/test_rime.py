from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from prefmoe.errors import PrefMoEError
from prefmoe.models.ensemble import MREnsemble, Rime
from prefmoe.models.mr import MR
from prefmoe.prefs.pool import PreferencePool
from prefmoe.training.batches import SegmentBank
from prefmoe.training.config import TrainConfig, train_preset
from prefmoe.training.rime import (
    ANNOTATORS_FILE,
    RimeConfig,
    RimeFilter,
    Selection,
    beta_at,
    divergence,
    ensemble_log_probs,
    label_filter_hooks,
    model_train_config,
    random_subset_precision,
    select_pairs,
    selection_quality,
    trust_threshold,
)
from prefmoe.training.run import train_reward_model
from prefmoe.training.run_dir import RunDir
from prefmoe.training.trainer import TrainerHook
from tests.conftest import make_dataset
from tests.training.interrupt import Interrupt
from tests.training.planted import action_sum_pool

LN1000 = math.log(1000.0)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


# ----------------------------------------------------------------------------- the math
def test_ensemble_log_probs_are_the_log_of_the_mean_member_probability() -> None:
    logits = torch.tensor([[0.0, 2.0, -1.0], [1.0, -3.0, 4.0]])  # (M=2, N=3)
    p_second = torch.sigmoid(logits).mean(dim=0)
    expected = torch.log(torch.stack([1 - p_second, p_second], dim=-1))
    torch.testing.assert_close(ensemble_log_probs(logits), expected)


def test_ensemble_log_probs_stay_finite_for_huge_logits() -> None:
    log_p = ensemble_log_probs(torch.tensor([[500.0], [600.0], [700.0]]))
    assert torch.isfinite(log_p).all()
    assert log_p[0, 0] == pytest.approx(-500.0 - math.log(3.0) + math.log(1 + math.exp(-100) + math.exp(-200)))


def test_divergence_is_the_cross_entropy_with_soft_tie_targets() -> None:
    log_p = torch.log(torch.tensor([[0.5, 0.5], [0.2, 0.8], [0.2, 0.8]]))
    l = divergence(log_p, torch.tensor([1.0, 0.0, 0.5]))
    torch.testing.assert_close(l, torch.tensor([math.log(2), -math.log(0.2), -0.5 * math.log(0.16)]))


def test_the_trust_threshold_follows_the_formula_with_the_uncertainty_capped() -> None:
    cfg = RimeConfig()
    assert trust_threshold(0.0, 0.0, 3.0, cfg) == pytest.approx(-math.log(1e-8))
    assert trust_threshold(1.0, 0.5, 3.0, cfg) == pytest.approx(0.0 + 0.5 + 1.5, abs=1e-6)
    assert trust_threshold(1.0, 10.0, 3.0, cfg) == pytest.approx(0.5 + 3.0, abs=1e-6)


def test_beta_decays_linearly_from_three_to_one_over_the_warmup_span() -> None:
    cfg = RimeConfig()
    assert beta_at(1, 10, cfg) == pytest.approx(3.0)
    assert beta_at(6, 10, cfg) == pytest.approx(2.0)
    assert beta_at(11, 10, cfg) == pytest.approx(1.0)
    assert beta_at(500, 10, cfg) == pytest.approx(1.0)
    assert beta_at(1, 0, cfg) == pytest.approx(1.0)


def test_pairs_over_the_flip_threshold_are_flipped_and_never_also_trusted() -> None:
    losses = torch.tensor([0.1, 3.0, 8.0, 8.0, 9.0])
    labels = torch.tensor([1.0, 0.0, 1.0, 0.5, 0.0])
    sel = select_pairs(losses, labels, tau_lo=20.0, tau_up=LN1000, flipping=True)  # tau_lo above tau_up
    assert sel.flipped.tolist() == [False, False, True, False, True]
    assert sel.trusted.tolist() == [True, True, False, True, False]  # the tie at 8.0 is trusted, not flipped
    assert sel.labels.tolist() == [1.0, 0.0, 0.0, 0.5, 1.0]


def test_a_tie_is_never_flipped_however_large_its_divergence() -> None:
    sel = select_pairs(torch.tensor([50.0]), torch.tensor([0.5]), tau_lo=1.0, tau_up=LN1000, flipping=True)
    assert not sel.flipped.any() and not sel.trusted.any()
    assert sel.labels.tolist() == [0.5]


def test_pairs_between_the_thresholds_are_left_out_and_nothing_flips_while_flipping_is_off() -> None:
    losses = torch.tensor([0.2, 2.0, 8.0])
    labels = torch.tensor([0.0, 1.0, 1.0])
    on = select_pairs(losses, labels, tau_lo=1.0, tau_up=LN1000, flipping=True)
    assert on.trusted.tolist() == [True, False, False] and on.flipped.tolist() == [False, False, True]
    off = select_pairs(losses, labels, tau_lo=1.0, tau_up=LN1000, flipping=False)
    assert off.trusted.tolist() == [True, False, False] and not off.flipped.any()
    assert torch.equal(off.labels, labels)


# ----------------------------------------------------------------------------- the hook on hand-made divergences
class FixedLosses(RimeFilter):
    """A RimeFilter whose divergences are given per epoch instead of computed by a model."""

    def __init__(self, losses: list[list[float]], **kwargs) -> None:
        super().__init__(**kwargs)
        self.losses = [torch.tensor(x) for x in losses]

    def divergences(self, model, bank, labels, batch_size=512):
        return self.losses.pop(0)


def _fake_trainer(labels: list[float], warmup_epochs: float) -> SimpleNamespace:
    return SimpleNamespace(train_labels=torch.tensor(labels), model=None, train_bank=None, run=None,
                           config=TrainConfig(warmup_epochs=warmup_epochs))


def test_rho_is_an_ema_of_the_largest_trusted_divergence_and_u_their_variance() -> None:
    epochs = [[0.1, 0.5, 2.0, 30.0], [0.1, 0.2, 0.3, 30.0]]
    hook = FixedLosses(epochs, config=RimeConfig(no_flip_epochs=0))
    trainer = _fake_trainer([0.0, 1.0, 0.0, 1.0], warmup_epochs=2)
    rows, labels = hook.on_epoch_start(trainer, 1)
    # epoch 1: rho = U = 0 so tau_lo = -ln(1e-8) ~ 18.4; the pair at 30 exceeds ln 1000 and is flipped
    assert hook.last_metrics["rime/tau_lo"] == pytest.approx(-math.log(1e-8))
    assert rows.tolist() == [0, 1, 2, 3] and labels.tolist() == [0.0, 1.0, 0.0, 0.0]
    assert hook.rho == pytest.approx(0.1 * 2.0)
    assert hook.uncertainty == pytest.approx(float(np.var([0.1, 0.5, 2.0])))
    rho1, u1 = hook.rho, hook.uncertainty
    hook.on_epoch_start(trainer, 2)
    assert hook.last_metrics["rime/rho"] == pytest.approx(rho1)
    expected_tau = -math.log(rho1 + 1e-8) + 0.5 * rho1 + min(beta_at(2, 2, hook.config) * u1, 3.0)
    assert hook.last_metrics["rime/tau_lo"] == pytest.approx(expected_tau)
    assert hook.rho == pytest.approx(0.9 * rho1 + 0.1 * 0.3)


def test_the_std_uncertainty_is_the_square_root_of_the_variance() -> None:
    hook = FixedLosses([[0.1, 0.5, 2.0]], config=RimeConfig(uncertainty="std"))
    hook.on_epoch_start(_fake_trainer([0.0, 1.0, 0.0], warmup_epochs=0), 1)
    assert hook.uncertainty == pytest.approx(float(np.std([0.1, 0.5, 2.0])))


def test_no_pair_is_flipped_during_the_warmup_epochs() -> None:
    hook = FixedLosses([[9.0, 0.1]] * 4)
    trainer = _fake_trainer([1.0, 0.0], warmup_epochs=2)
    flips = []
    for epoch in range(1, 5):
        hook.on_epoch_start(trainer, epoch)
        flips.append(hook.last_metrics["rime/n_flipped"])
    assert flips == [0.0, 0.0, 1.0, 1.0]


def test_the_filter_state_round_trips_through_state_dict() -> None:
    pool = _pool_with_truth()
    hook = FixedLosses([[0.1, 9.0, 0.2, 0.3]] * 2, pool=pool, config=RimeConfig(no_flip_epochs=0))
    hook.on_epoch_start(_fake_trainer(pool.label.tolist(), 0), 1)
    other = RimeFilter(pool=pool)
    other.load_state_dict(hook.state_dict())
    assert (other.rho, other.uncertainty, other.ann_epochs) == (hook.rho, hook.uncertainty, hook.ann_epochs)
    assert np.array_equal(other.ann_trusted, hook.ann_trusted)


# ----------------------------------------------------------------------------- diagnostics against the truth
def _pool_with_truth() -> PreferencePool:
    return PreferencePool(
        start0=np.zeros(4, np.int64), start1=np.ones(4, np.int64), segment_len=2,
        label=np.array([1.0, 1.0, 0.0, 0.5], np.float32), gt_label=np.array([1.0, 0.0, 1.0, 0.5], np.float32),
        corrupted=np.array([False, True, True, False]), annotator=np.array([0, 0, 1, 1]),
        annotator_type=np.array([0, 0, 1, 1]),
    )


def test_selection_quality_counts_precision_exclusions_and_flip_accuracy() -> None:
    pool = _pool_with_truth()
    sel = Selection(trusted=torch.tensor([True, True, False, True]), flipped=torch.tensor([False, False, True, False]),
                    labels=torch.tensor([1.0, 1.0, 1.0, 0.5]))
    q = selection_quality(sel, pool.label, pool)
    assert q["rime/pool_precision"] == pytest.approx(1 / 3)  # decided rows 0-2, row 0 correct
    assert q["rime/trusted_precision"] == pytest.approx(1 / 2)  # trusted decided rows 0, 1
    assert q["rime/clean_excluded"] == pytest.approx(0.0)
    assert q["rime/flip_accuracy"] == pytest.approx(1.0)
    assert q["rime/train_precision"] == pytest.approx(2 / 3)
    assert q["rime/trusted_uncorrupted"] == pytest.approx(2 / 3)
    assert q["rime/corrupted_flipped"] == pytest.approx(1 / 2)


def test_a_random_subset_of_the_whole_pool_has_the_pools_precision() -> None:
    pool = _pool_with_truth()
    assert random_subset_precision(pool, pool.n_labels) == pytest.approx(1 / 3)


# ----------------------------------------------------------------------------- segment-length rescaling
class ConstantStepReward(nn.Module):
    """Members whose per-step reward is a fixed function of the segment's first observation, so scores grow ~T."""

    def forward(self, observations, actions, timesteps, mask):
        per_step = torch.tanh(observations[:, :1, 0])  # (2B, 1)
        member = torch.stack([per_step, 0.5 * per_step, 2 * per_step]) * mask.float()  # (3, 2B, T)
        scores = member.sum(dim=2)
        return SimpleNamespace(score=scores.mean(0), member_scores=scores)


def test_divergences_are_rescaled_so_a_longer_segment_reads_like_the_reference_length() -> None:
    ds = make_dataset(n_episodes=4, length=60)
    starts = np.array([0, 1, 2, 60, 61, 120], np.int64)

    def losses(seg: int) -> torch.Tensor:
        pool = PreferencePool(start0=starts, start1=starts[::-1].copy(), segment_len=seg,
                              label=np.array([1.0, 0.0, 1.0, 0.0, 0.5, 1.0], np.float32))
        bank = SegmentBank(ds, pool)
        return RimeFilter(RimeConfig(reference_len=10)).divergences(ConstantStepReward(), bank,
                                                                    torch.as_tensor(pool.label))

    torch.testing.assert_close(losses(40), losses(10))


# ----------------------------------------------------------------------------- wiring
def test_rime_gets_adam_at_3e4_with_a_warmup_over_30_percent_of_the_epochs() -> None:
    cfg = model_train_config(Rime, train_preset("cpu"), {"epochs": 20})
    assert (cfg.lr, cfg.weight_decay, cfg.min_lr_ratio, cfg.warmup_epochs) == (3e-4, 0.0, 1.0, 6.0)
    paper = model_train_config(Rime, train_preset("paper"))
    assert paper.warmup_epochs == 3000.0


def test_user_overrides_win_over_the_models_train_defaults() -> None:
    cfg = model_train_config(Rime, train_preset("cpu"), {"lr": 1e-3, "warmup_epochs": 2.0, "batch_size": None})
    assert (cfg.lr, cfg.warmup_epochs, cfg.batch_size) == (1e-3, 2.0, train_preset("cpu").batch_size)
    assert model_train_config(MR, train_preset("cpu")) == train_preset("cpu")


def test_only_rime_asks_for_a_filter_and_a_given_one_is_not_added_twice() -> None:
    from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY

    rime = Rime(TINY, OBS_DIM, ACT_DIM)
    (hook,) = label_filter_hooks(rime)
    assert isinstance(hook, RimeFilter)
    assert label_filter_hooks(rime, given=(hook,)) == ()
    assert label_filter_hooks(MREnsemble(TINY, OBS_DIM, ACT_DIM)) == ()


def test_an_unknown_filter_name_is_a_user_error() -> None:
    from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY

    rime = Rime(TINY, OBS_DIM, ACT_DIM)
    rime.label_filter = "nope"
    with pytest.raises(PrefMoEError, match="unknown label filter"):
        label_filter_hooks(rime)


def test_an_invalid_rime_config_names_the_field() -> None:
    with pytest.raises(PrefMoEError, match="uncertainty"):
        RimeConfig(uncertainty="mad")


# ----------------------------------------------------------------------------- end to end
@pytest.fixture
def noisy():
    ds = make_dataset(n_episodes=8, length=40)
    return ds, action_sum_pool(ds, n_pairs=120, seg=10, noise=0.3)


def _train(noisy, out: Path, extra: tuple[TrainerHook, ...] = ()) -> tuple[RimeFilter, object]:
    ds, pool = noisy
    tcfg = model_train_config(Rime, train_preset("smoke"), {"epochs": 4, "warmup_epochs": 1.0, "lr": 1e-3})
    train_pool, _ = pool.split(tcfg.val_fraction, 0)
    hook = RimeFilter(pool=train_pool)
    result = train_reward_model(ds, pool, model="rime", preset="smoke", out=out, seed=0, device="cpu",
                                hooks=(hook, *extra), train_overrides=tcfg.to_dict(),
                                model_overrides={"mr_hidden": 16, "mr_layers": 2})
    return hook, result


def test_rime_trains_end_to_end_and_writes_the_annotator_shares(noisy, tmp_path) -> None:
    hook, result = _train(noisy, tmp_path / "run")
    assert result.summary["finished"]
    assert 0 < hook.last_metrics["rime/trust_ratio"] <= 1
    assert hook.last_metrics["rime/flipping"] == 1.0
    report = json.loads((tmp_path / "run" / ANNOTATORS_FILE).read_text())
    assert report["epoch"] == 4 and report["flipping_epochs"] == 3
    assert sorted(a["annotator"] for a in report["annotators"]) == [0, 1, 2, 3]
    assert all(0 <= a["trusted"] <= 1 and 0 <= a["trusted_mean"] <= 1 for a in report["annotators"])


def test_an_interrupted_rime_run_resumes_to_the_same_weights_and_filter_state(noisy, tmp_path) -> None:
    full_hook, full = _train(noisy, tmp_path / "full")
    with pytest.raises(KeyboardInterrupt):
        _train(noisy, tmp_path / "cut", extra=(Interrupt(2),))
    cut_hook, resumed = _train(noisy, tmp_path / "cut")
    assert resumed.resumed
    assert cut_hook.rho == full_hook.rho and cut_hook.uncertainty == full_hook.uncertainty
    assert cut_hook.last_metrics == pytest.approx(full_hook.last_metrics, nan_ok=True)
    for (name, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    rows = RunDir(tmp_path / "cut").read_metrics()
    assert [r["train/loss"] for r in rows] == [r["train/loss"] for r in RunDir(tmp_path / "full").read_metrics()]


def test_flipping_starts_with_the_first_epoch_that_begins_after_a_fractional_warmup() -> None:
    hook = FixedLosses([[9.0, 0.1]] * 2)
    trainer = _fake_trainer([1.0, 0.0], warmup_epochs=0.9)
    hook.on_epoch_start(trainer, 1)
    assert hook.last_metrics["rime/flipping"] == 0.0
    hook.on_epoch_start(trainer, 2)
    assert hook.last_metrics["rime/flipping"] == 1.0
