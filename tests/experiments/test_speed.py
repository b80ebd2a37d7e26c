"""The speed-benchmark plumbing: FLOP accounting, timed workloads, the report's keys (tiny sizes, one thread)."""

from __future__ import annotations

import json

import pytest
import torch

from prefmoe.cli.main import main
from prefmoe.experiments import speed
from prefmoe.models.config import model_preset
from prefmoe.models.registry import build_model

REAL_MATMUL_PEAK = speed.matmul_peak  # before the fixture patches it


@pytest.fixture(autouse=True)
def _one_thread_and_a_fixed_peak(monkeypatch: pytest.MonkeyPatch) -> None:
    torch.set_num_threads(1)
    # the peak is measured with seconds of large matmuls; the plumbing tests need only a number
    monkeypatch.setattr(speed, "matmul_peak",
                        lambda dtype=torch.float32, **_: 100.0 if dtype == torch.float32 else 200.0)


def test_matmul_peak_measures_a_positive_rate() -> None:
    assert REAL_MATMUL_PEAK(torch.float32, n=64, repeats=2, min_s=0.01) > 0


def test_step_flops_of_mr_match_the_analytic_count_of_its_mlp() -> None:
    config = model_preset("smoke").replace(mr_hidden=8, mr_layers=2)
    model = build_model("mr", config, 3, 2)
    batch = speed.random_pair_batch(pairs=4, segment=5, obs_dim=3, act_dim=2)
    flops = speed.step_flops(model, batch, torch.ones(4))
    n = 8 * 5  # segments x steps
    forward = 2 * n * (5 * 8 + 8 * 8 + 8 * 1)
    first_input_grad = 2 * n * 5 * 8  # the input needs no gradient, so backward skips it
    assert flops == 3 * forward - first_input_grad
    assert all(p.grad is None for p in model.parameters())


def test_a_reward_workload_trains_its_model() -> None:
    w = speed.reward_workload("prefmmt", "smoke", pairs=4)
    before = [p.detach().clone() for p in w.model.parameters()]
    seconds = w.run(2)
    assert seconds > 0 and w.flops > 0
    assert any(not torch.equal(a, b) for a, b in zip(before, w.model.parameters(), strict=True))


def test_bench_reward_reports_rates_against_the_peak() -> None:
    report = speed.bench_reward(["mr"], "smoke", repeats=2, steps=1, precisions=("fp32", "bf16"), pairs=4)
    assert report["peak"] == {"fp32_gflops": 100.0, "bf16_gflops": 200.0}
    row, bf16 = report["mr"], report["mr@bf16"]
    assert row["pairs_per_s"] == pytest.approx(4 / row["step_s"])
    assert row["fraction_of_peak"] == pytest.approx(row["gflops"] / 100.0)
    assert len(row["step_s_all"]) == 2 and row["peak_rss_mb"] > 0 and bf16["precision"] == "bf16"


def test_bench_iql_reports_updates_per_second() -> None:
    row = speed.bench_iql(batch_size=16, updates=3, repeats=1, n_transitions=64, fp32_peak=100.0)
    assert row["updates_per_s"] > 0 and row["fraction_of_peak"] == pytest.approx(row["gflops"] / 100.0)


def test_cli_bench_speed_json_is_keyed_by_model(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "speed", "--what", "reward", "--preset", "smoke", "--json", "--models", "mr",
                 "--repeats", "1", "--threads", "1"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and set(report) == {"peak", "mr"}
    assert report["mr"]["pairs_per_s"] > 0 and report["mr"]["peak_rss_mb"] > 0 and report["peak"]["threads"] == 1


def test_cli_bench_speed_relabel_adds_transitions_per_second(capsys: pytest.CaptureFixture[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import prefmoe.relabel.speed as relabel_speed

    monkeypatch.setattr(relabel_speed, "measure_relabel_speed",
                        lambda models, preset, n_transitions: {m: {"transitions_per_s": 5.0, "gflops_per_s": 1.0}
                                                               for m in models})
    assert main(["bench", "speed", "--what", "relabel", "--json", "--models", "mr", "pt"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["mr"]["transitions_per_s"] == 5.0 and report["pt"]["relabel_fraction_of_peak"] == 0.01


@pytest.mark.parametrize("argv, fragment", [
    (["--models", "nope"], "unknown reward model"),
    (["--repeats", "0"], "--repeats must be at least 1"),
])
def test_cli_bench_speed_rejects_bad_input_with_one_line(argv: list[str], fragment: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "speed", *argv]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1
