"""Router diagnostics: context spread, expert correlation and spread, the gradient-norm split, and where they are
recorded (the metrics CSV and the reward eval JSON)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from prefmoe.models.prefmoe import PrefMoE
from prefmoe.training.metrics import evaluate_reward_model
from prefmoe.training.router_diagnostics import (
    context_spread,
    expert_correlation,
    expert_spread,
    gradient_norms,
    router_diagnostics,
)
from prefmoe.training.run import train_reward_model
from prefmoe.training.run_dir import RunDir
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY, segments
from tests.training.planted import two_criteria


def test_context_spread_is_zero_for_identical_segments_and_scale_free() -> None:
    c = np.tile(np.array([[1.0, -2.0, 0.5]]), (10, 1))
    assert context_spread(c) == 0.0
    rng = np.random.default_rng(0)
    varied = rng.normal(size=(50, 3)) + 3.0
    assert context_spread(varied) > 0.1
    assert context_spread(10 * varied) == pytest.approx(context_spread(varied))
    assert context_spread(np.zeros((5, 0))) is None  # the uniform gate's empty context


def test_expert_correlation_is_one_for_identical_experts_and_below_one_for_different_ones() -> None:
    rng = np.random.default_rng(1)
    rho = rng.normal(size=(100, 1))
    assert expert_correlation(np.hstack([rho, rho, rho])) == pytest.approx(1.0)
    assert expert_correlation(np.hstack([rho, 2 * rho + 1])) == pytest.approx(1.0)  # one function up to scale
    different = np.hstack([rho, rng.normal(size=(100, 1)), -rho])
    assert expert_correlation(different) < 0.5
    assert expert_correlation(rho) is None  # K = 1


def test_expert_spread_is_zero_when_the_experts_agree_and_grows_with_their_disagreement() -> None:
    rng = np.random.default_rng(2)
    rho = rng.normal(size=(200, 1))
    g = np.full((200, 2), 0.5)
    assert expert_spread(np.hstack([rho, rho]), g) == pytest.approx(0.0)
    small = expert_spread(np.hstack([rho, rho + 0.1 * rng.normal(size=(200, 1))]), g)
    large = expert_spread(np.hstack([rho, rho + 1.0 * rng.normal(size=(200, 1))]), g)
    assert 0 < small < large
    one_hot = np.tile([1.0, 0.0], (200, 1))  # all weight on one expert: the mixture is that expert
    assert expert_spread(np.hstack([rho, rng.normal(size=(200, 1))]), one_hot) == pytest.approx(0.0)


def test_gate_entropies_of_uniform_and_one_hot_gates() -> None:
    k = 4
    uniform = router_diagnostics(np.full((8, k), 1 / k))
    assert uniform["gate_entropy"] == pytest.approx(math.log(k))
    assert uniform["mean_gate_entropy"] == pytest.approx(math.log(k))
    one_hot = router_diagnostics(np.eye(k)[np.arange(8) % k])
    assert one_hot["gate_entropy"] == pytest.approx(0.0) and one_hot["mean_gate_entropy"] == pytest.approx(math.log(k))


def test_gradient_norm_split_sums_in_squares_to_the_total_gradient_norm() -> None:
    torch.manual_seed(0)
    moe = PrefMoE(TINY, OBS_DIM, ACT_DIM)
    out = moe(*segments(batch=6))
    (out.score.square().mean() + out.aux_loss).backward()
    groups = moe.gradient_groups()
    assert sorted(groups) == ["backbone", "experts", "router"]
    ids = [id(p) for ps in groups.values() for p in ps]
    assert sorted(ids) == sorted(id(p) for p in moe.parameters())  # a partition: every parameter once
    norms = gradient_norms(groups)
    total = torch.nn.utils.clip_grad_norm_(list(moe.parameters()), float("inf"))
    assert norms["total"] == pytest.approx(float(total), rel=1e-5)
    assert sum(norms[k] ** 2 for k in groups) == pytest.approx(norms["total"] ** 2, rel=1e-5)
    assert norms["router"] > 0 and norms["experts"] > 0


def test_training_records_router_diagnostics_in_the_metrics_csv_and_the_eval_json(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    ds, pool = two_criteria(n_pairs=200)
    run = train_reward_model(ds, pool, model="prefmoe", preset="smoke", out=tmp_path / "rm", seed=0, device="cpu",
                             model_overrides={"experts": 2}, train_overrides={"epochs": 2})
    rows = RunDir(run.path).read_metrics()
    keys = ("router/mutual_information", "router/context_spread", "router/gate_entropy",
            "router/mean_gate_entropy", "router/expert_correlation", "router/expert_spread", "grad/router",
            "grad/experts", "grad/backbone", "grad/total", "grad/router_to_experts")
    for key in keys:
        assert all(math.isfinite(r[key]) for r in rows), key
    r = rows[-1]
    assert r["grad/router_to_experts"] == pytest.approx(r["grad/router"] / r["grad/experts"], rel=1e-6)
    assert r["router/context_spread"] > 0 and -1 <= r["router/expert_correlation"] <= 1
    m = evaluate_reward_model(run.model, run.config, ds, pool, n_shuffles=20)
    routing = m["routing"]
    assert routing["mean_gate_entropy"] >= routing["gate_entropy"] - 1e-9
    assert routing["mean_gate_entropy"] - routing["gate_entropy"] == pytest.approx(routing["mutual_information"])
    grads = routing["gradient_norms"]
    assert grads["total"] ** 2 == pytest.approx(grads["router"] ** 2 + grads["experts"] ** 2
                                                 + grads["backbone"] ** 2, rel=1e-5)
    assert all(p.grad is None for p in run.model.parameters())  # the evaluation's gradients are cleared


def test_a_model_without_gates_records_no_router_metrics(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    ds, pool = two_criteria(n_pairs=120)
    run = train_reward_model(ds, pool, model="prefmmt", preset="smoke", out=tmp_path / "mmt", seed=0, device="cpu",
                             train_overrides={"epochs": 1})
    row = RunDir(run.path).read_metrics()[0]
    assert not any(k.startswith(("router/", "grad/")) for k in row)
    assert evaluate_reward_model(run.model, run.config, ds, pool, n_shuffles=5)["routing"] is None


def test_the_uniform_gate_has_no_context_spread_and_no_router_gradient(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    ds, pool = two_criteria(n_pairs=120)
    run = train_reward_model(ds, pool, model="prefmoe-uniform", preset="smoke", out=tmp_path / "u", seed=0,
                             device="cpu", model_overrides={"experts": 2}, train_overrides={"epochs": 1})
    row = RunDir(run.path).read_metrics()[0]
    assert math.isnan(row["router/context_spread"]) and row["router/mutual_information"] == pytest.approx(0.0)
    assert row["grad/router"] == 0.0 and row["grad/experts"] > 0
    routing = evaluate_reward_model(run.model, run.config, ds, pool, n_shuffles=5)["routing"]
    assert routing["context_spread"] is None and routing["gradient_norms"]["router_to_experts"] == 0.0
