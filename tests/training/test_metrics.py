from __future__ import annotations

import numpy as np
import pytest
import torch

from prefmoe.prefs.crowd import crowd_config, identifiable_groups, simulate_pool, type_agreement
from prefmoe.prefs.stats import pool_stats
from prefmoe.training.metrics import evaluate_reward_model, gt_accuracy
from prefmoe.training.run import train_reward_model
from tests.conftest import make_dataset
from tests.prefs.toy_locomotion import make_locomotion_dataset
from tests.training.planted import action_sum_pool


@pytest.fixture(scope="module")
def prefmoe_run(tmp_path_factory):
    torch.set_num_threads(1)
    ds = make_dataset(n_episodes=8, length=40)
    pool = action_sum_pool(ds, n_pairs=200, seg=10, noise=0.1)
    run = train_reward_model(ds, pool, model="prefmoe", preset="smoke", out=tmp_path_factory.mktemp("run"),
                             device="cpu", model_overrides={"experts": 3}, train_overrides={"epochs": 3, "lr": 1e-3})
    return ds, pool, run


def test_gt_accuracy_ignores_unknown_and_tied_ground_truth() -> None:
    logits = np.array([1.0, -1.0, 2.0, 3.0, -0.5])
    gt = np.array([1.0, 1.0, 0.5, np.nan, 0.0], dtype=np.float32)
    assert gt_accuracy(logits, gt) == (pytest.approx(2 / 3), 3)
    assert gt_accuracy(logits, None) == (None, 0)


def test_eval_on_the_runs_own_pool_scores_its_validation_split_with_all_metrics(prefmoe_run) -> None:
    ds, pool, run = prefmoe_run
    m = evaluate_reward_model(run.model, run.config, ds, pool, n_shuffles=20)
    _, val = pool.split(0.1, 0)
    assert m["split"] == "validation" and m["n_labels"] == val.n_labels
    assert m["val_loss"] == pytest.approx(run.summary["best_val_loss"], rel=1e-5)
    for key in ("val_accuracy", "gt_accuracy", "return_spearman", "bayes_ceiling"):
        assert m[key] is not None and np.isfinite(m[key]), key
    assert m["bayes_ceiling"] == pytest.approx(pool_stats(val)["bayes_ceiling"])
    r = m["routing"]
    assert len(r["utilization"]) == 3 and sum(r["utilization"]) == pytest.approx(1.0)
    assert 0 <= r["mutual_information"] <= np.log(3) + 1e-9 and 0 <= r["entropy"] <= np.log(3) + 1e-9
    for key in ("ami_type", "ami_annotator", "ami_corrupted"):
        assert key in r


def test_eval_on_another_pool_scores_all_of_it_and_reports_null_for_truth_it_lacks(prefmoe_run) -> None:
    ds, _, run = prefmoe_run
    other = action_sum_pool(ds, n_pairs=50, seg=10, seed=7)
    other.annotator_type = None
    m = evaluate_reward_model(run.model, run.config, ds, other, n_shuffles=20)
    assert m["split"] == "all" and m["n_labels"] == 50
    assert m["routing"]["ami_type"] is None
    assert m["routing"]["ami_corrupted"] is None  # no label was corrupted: nothing to tell apart


def test_models_without_gates_report_no_routing(tmp_path) -> None:
    ds = make_dataset(n_episodes=8, length=40)
    pool = action_sum_pool(ds, n_pairs=100, seg=10)
    run = train_reward_model(ds, pool, model="mr", preset="smoke", out=tmp_path / "mr", device="cpu")
    m = evaluate_reward_model(run.model, run.config, ds, pool)
    assert m["routing"] is None and m["gt_accuracy"] is not None


def test_the_ceilings_range_and_size_are_those_of_the_evaluated_validation_labels(prefmoe_run) -> None:
    ds, pool, run = prefmoe_run
    m = evaluate_reward_model(run.model, run.config, ds, pool, n_shuffles=0)
    stats = pool_stats(pool.split(0.1, 0)[1])
    assert m["bayes_ceiling_n"] == stats["bayes_ceiling_n"] == m["n_non_tie"]
    assert m["bayes_ceiling_ci95"] == stats["bayes_ceiling_ci95"]


def test_accuracy_by_type_scores_each_types_non_tie_labels_against_their_ceiling() -> None:
    from prefmoe.prefs.pool import PreferencePool
    from prefmoe.training.metrics import accuracy_by_type

    pool = PreferencePool(start0=np.zeros(5, np.int64), start1=np.zeros(5, np.int64), segment_len=1,
                          label=np.array([1.0, 0.0, 0.5, 1.0, 0.0], np.float32),
                          annotator_type=np.array([0, 0, 0, 1, -1]),
                          p_second=np.array([0.9, 0.3, np.nan, 0.6, 0.5], np.float32))
    out = accuracy_by_type(np.array([2.0, 1.0, 0.0, 3.0, -1.0]), pool)
    assert out["0"] == {"n": 2, "accuracy": 0.5, "bayes_ceiling": pytest.approx(0.8)}
    assert out["1"] == {"n": 1, "accuracy": 1.0, "bayes_ceiling": pytest.approx(0.6)}
    assert set(out) == {"0", "1"}


def test_an_annotator_models_eval_on_a_simulated_crowd_names_the_type_groups_and_the_ami_ceiling(tmp_path) -> None:
    ds = make_locomotion_dataset(n_episodes=12, length=60, seed=0)
    pool = simulate_pool(ds, crowd_config("types", n_annotators=8, seed=0), 150, 15)
    run = train_reward_model(ds, pool, model="prefmoe-annotator", preset="smoke", out=tmp_path / "run",
                             device="cpu", train_overrides={"epochs": 1})
    a = evaluate_reward_model(run.model, run.config, ds, pool, n_shuffles=10)["annotators"]
    groups = identifiable_groups(type_agreement(pool, ds))
    assert a["type_groups"] == groups.tolist() and len(groups) == 6
    assert 0.0 < a["ami_type_ceiling"] <= 1.0 and a["ami_group_null"] is not None
