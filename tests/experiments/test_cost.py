"""Cost estimates of a sweep's unfinished cells from finished records' stage times, and `bench --list` showing
them, with `reuse` for cells a --reuse folder holds."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from prefmoe.cli.sweep import run_spec_command
from prefmoe.experiments.cost import StageEstimate, StageTimes, cell_cost, hours
from prefmoe.experiments.pipeline import PipelineConfig
from prefmoe.experiments.spec import resolve_cells
from prefmoe.experiments.sweep import run_sweep
from tests.experiments.pipeline_fixtures import local_locator, quiet, tiny_spec


def _record(task: str, model: str, seed: int, stages: dict[str, float], algo: str | None = "iql",
            steps: int = 100_000) -> dict:
    result = {"policy_config": {"algo": algo, "steps": steps}} if algo else {}
    return {"config": {"task": task, "model": model, "seed": seed}, "result": result,
            "timings": {"machine": "AMD EPYC, 2 cores", "stages": {k: {"seconds": v} for k, v in stages.items()}}}


def test_stage_times_take_medians_scale_by_updates_and_fall_back_to_other_tasks_then_to_the_base_model() -> None:
    times = StageTimes.from_records([
        _record("button-press", "oracle", 0, {"policy": 1000.0}),
        _record("button-press", "oracle", 1, {"policy": 3000.0}),
        _record("button-press", "zero", 0, {"policy": 2600.0}),
        _record("button-press", "bc", 0, {"policy": 500.0}, algo="bc"),
        _record("button-press", "pt", 0, {"policy": 2000.0, "relabel": 9.0, "shared reward": 240.0}),
        _record("button-press", "pt", 0, {"policy": 2200.0, "relabel": 30.0, "shared reward": 240.0}),  # same model
        _record("button-press", "pt", 1, {"shared reward": 300.0}, algo=None),  # a reward-stage cell
        _record("window-close", "prefmoe", 0, {"reward": 900.0}, algo=None),
    ])
    assert times.records == 8 and times.machines == {"AMD EPYC, 2 cores"}
    assert times.policy_seconds("button-press", "iql", 100_000) == StageEstimate(2200.0)  # median of 5 records
    assert times.policy_seconds("button-press", "bc", 100_000) == StageEstimate(500.0)
    assert times.policy_seconds("button-press", "iql", 300_000) == StageEstimate(3 * 2200.0)  # scaled by updates
    assert times.policy_seconds("window-close", "iql", 50_000) == StageEstimate(1100.0, "other tasks")
    assert times.policy_seconds("window-close", "awac", 100_000) is None
    assert times.reward_seconds("button-press", "pt") == StageEstimate(270.0)  # seed 0's model once: 240, 300
    assert times.reward_seconds("button-press", "prefmoe") == StageEstimate(900.0, "other tasks")
    # a router variant without records of its own: the model it derives from (PrefMoE), here on another task
    assert times.reward_seconds("button-press", "prefmoe-router-stats") == StageEstimate(900.0,
                                                                                        "prefmoe's, other tasks")
    assert times.reward_seconds("window-close", "prefmoe-uniform") == StageEstimate(900.0, "prefmoe's")
    assert times.reward_seconds("button-press", "mr") is None


def test_cell_cost_counts_the_reward_model_once_and_names_the_stages_without_an_estimate() -> None:
    times = StageTimes.from_records([_record("button-press", "oracle", 0, {"policy": 1800.0}),
                                     _record("button-press", "pt", 0, {"shared reward": 240.0}, algo=None)])
    cell = PipelineConfig(task="button-press", model="pt", preset="cpu", seed=1)
    assert cell_cost(cell, times, reward_pending=True).seconds == 2040.0
    assert cell_cost(cell, times, reward_pending=False).seconds == 1800.0  # a shared model already counted
    reward_only = PipelineConfig(task="button-press", model="pt", preset="cpu", seed=1, stage="reward")
    assert cell_cost(reward_only, times, reward_pending=True).seconds == 240.0
    oracle = PipelineConfig(task="button-press", model="oracle", preset="cpu", seed=2)
    assert cell_cost(oracle, times, reward_pending=True).seconds == 1800.0  # a reference method has no reward model
    borrowed = cell_cost(PipelineConfig(task="window-close", model="mr", preset="cpu"), times, reward_pending=True)
    assert (borrowed.seconds, borrowed.unknown) == (1800.0, ("reward",))
    assert borrowed.borrowed == (("policy", "other tasks"),)
    assert borrowed.words() == "~30 min (policy: other tasks) + reward ?"
    nothing = cell_cost(PipelineConfig(task="window-close", model="mr", preset="cpu"), StageTimes(), True)
    assert (nothing.seconds, nothing.unknown, nothing.words()) == (0.0, ("reward", "policy"), "reward ? + policy ?")
    assert (hours(2100), hours(7200 * 1.05)) == ("35 min", "2.1 h")


def test_bench_list_shows_reused_cells_and_estimates_the_rest_from_finished_records(button_press, tmp_path,
                                                                                   capsys):
    done = tiny_spec(button_press, [{"model": "oracle"}], seeds=[0])
    run_sweep(done, resolve_cells(done), tmp_path / "refs", local_locator(tmp_path), progress=False, write=quiet)
    path = tmp_path / "spec.json"
    spec = tiny_spec(button_press, [{"model": ["oracle", "mr"]}], seeds=[0, 1])
    path.write_text(json.dumps({"name": "tiny", "defaults": spec.defaults, "grids": list(spec.grids), "seeds": [0, 1]}))
    argv = ["--out", str(tmp_path / "sw"), "--preset", "smoke", "--list", "--reuse", str(tmp_path / "refs")]
    assert run_spec_command(str(path), argv) == 0
    out, err = capsys.readouterr()
    lines = {line.split()[1].split("--")[1] + line.split()[1].split("--")[2]: line for line in out.splitlines()}
    assert lines["oracles0"].startswith("reuse") and "~" not in lines["oracles0"]
    assert lines["oracles1"].startswith("todo") and re.search(r"~\d+ min$", lines["oracles1"])
    assert lines["mrs0"].endswith("reward ?")  # IQL's time on this task is known, MR's reward model's is not
    assert re.match(r"3 cells to run: about \d+ min of one-thread cells, plus the stages without an estimate "
                    r"\(`\?`\) of 2 of them \(median stage times of 1 finished records", err)


@pytest.mark.parametrize("damage", ["{not json", "[]"])
def test_bench_list_skips_a_damaged_record_when_estimating(button_press, tmp_path, capsys, damage):
    path = tmp_path / "spec.json"
    spec = tiny_spec(button_press, [{"model": "mr"}])
    path.write_text(json.dumps({"name": "tiny", "defaults": spec.defaults, "grids": list(spec.grids)}))
    results = Path(tmp_path / "sw" / "results")
    results.mkdir(parents=True)
    (results / "x.json").write_text(damage)
    assert run_spec_command(str(path), ["--out", str(tmp_path / "sw"), "--preset", "smoke", "--list"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("todo") and out.rstrip().endswith("reward ? + policy ?")
    assert "of 0 finished records" in err


def test_the_sweep_status_line_gives_the_time_left_at_the_current_pace_as_the_estimates_do(monkeypatch) -> None:
    from prefmoe.experiments import sweep as sweep_module

    clock = [1000.0]
    monkeypatch.setattr(sweep_module.time, "time", lambda: clock[0])
    progress = sweep_module.Progress(total=12, skipped=2, show=False, write=lambda _line: None)
    assert progress.line().endswith("time left unknown")
    progress.update("start")
    progress.update("done", "a")
    clock[0] += 1800  # one cell in 30 min, 9 to go: 4.5 h
    assert progress.line() == "3/12 done (2 reused), 0 running, 0 failed, 0 missing; 4.5 h left"
