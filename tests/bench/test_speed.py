"""The speed-benchmark plumbing: FLOP accounting, timed workloads, the report's keys (tiny sizes, one thread)."""

from __future__ import annotations

import json
import statistics

import pytest
import torch

from prefmoe.bench import speed
from prefmoe.cli.main import main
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


def test_bench_iql_reports_ours_against_plain_and_stacked_against_separate_seeds() -> None:
    row = speed.bench_iql(batch_size=16, updates=4, repeats=2, n_transitions=64, fp32_peak=100.0, hidden_dim=16,
                          seeds=2)
    assert row["updates_per_s"] > 0 and row["fraction_of_peak"] == pytest.approx(row["gflops"] / 100.0)
    assert len(row["updates_per_s_all"]) == len(row["plain_updates_per_s_all"]) == 2 * speed.SPLIT
    ratios = [a / b for a, b in zip(row["updates_per_s_all"], row["plain_updates_per_s_all"], strict=True)]
    assert row["speedup_vs_plain"] == pytest.approx(statistics.median(ratios))  # of the per-round ratios
    assert row["seeds"] == 2 and row["stacked_updates_per_s"] > 0 and row["separate_updates_per_s"] > 0
    assert row["stacked_speedup"] > 0 and row["threads"] == 1


def test_plain_iql_baseline_is_the_same_update_as_ours() -> None:
    """The benchmark's baseline (CORL's code) and the project's IQL, from the same weights on the same batches."""
    from prefmoe.bench.iql_plain import PlainIQL
    from prefmoe.rl.config import IQLConfig
    from prefmoe.rl.iql import IQL
    from prefmoe.rl.replay import TransitionBuffer

    config = IQLConfig(steps=10, batch_size=32, hidden_dim=16, expectile=0.7, beta=3.0, device="cpu")
    ours = IQL(5, 2, config, torch.Generator().manual_seed(0), torch.device("cpu"))
    plain = PlainIQL(5, 2, hidden_dim=16, expectile=0.7, beta=3.0, steps=config.steps)
    with torch.no_grad():
        for member, q in enumerate((plain.qf.q1, plain.qf.q2)):
            for i, layer in enumerate(ours.q.layers):
                q[2 * i].weight.copy_(layer.weight[member].T)
                q[2 * i].bias.copy_(layer.bias[member, 0])
        plain.q_target.load_state_dict(plain.qf.state_dict())
        plain.vf.load_state_dict(ours.value.net.state_dict())
        plain.actor.load_state_dict(ours.actor.net.state_dict())
    buffer = TransitionBuffer(torch.randn(200, 2 * 5 + 2 + 2, generator=torch.Generator().manual_seed(1)), 5, 2)
    gen = torch.Generator().manual_seed(2)
    for step in range(5):
        b = buffer.sample(32, gen)
        losses = plain.train(b.obs, b.actions, b.rewards[:, None], b.next_obs, b.dones[:, None])
        metrics = ours.update(b, step)
        assert metrics[:3].tolist() == pytest.approx([losses["value_loss"], losses["q_loss"], losses["actor_loss"]],
                                                     rel=1e-4, abs=1e-6)
    torch.testing.assert_close(plain.actor[0].weight, ours.actor.net[0].weight, rtol=1e-4, atol=1e-6)


def test_cli_bench_speed_json_is_keyed_by_model(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "speed", "--what", "reward", "--preset", "smoke", "--json", "--models", "mr",
                 "--repeats", "1", "--threads", "1"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and set(report) == {"peak", "mr"}
    assert report["mr"]["pairs_per_s"] > 0 and report["mr"]["peak_rss_mb"] > 0 and report["peak"]["threads"] == 1


def test_cli_bench_speed_relabel_adds_transitions_per_second(capsys: pytest.CaptureFixture[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import prefmoe.bench.relabel_speed as relabel_speed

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
