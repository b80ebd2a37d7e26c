"""Cost estimates of a sweep's unfinished cells from finished records' stage times, `bench --list` showing them
(with `reuse` for cells a --reuse folder holds), and a runner's deadline (`bench --until`) starting only the cells
whose estimate ends by it."""

from __future__ import annotations

import datetime
import json
import re
from pathlib import Path

import pytest

from prefmoe.cli.sweep import parse_until, run_spec_command
from prefmoe.errors import PrefMoEError
from prefmoe.experiments import sweep as sweep_module
from prefmoe.experiments.cost import Deadline, StageEstimate, StageTimes, cell_cost, hours
from prefmoe.experiments.pipeline import PipelineConfig
from prefmoe.experiments.spec import resolve_cells
from prefmoe.experiments.sweep import SweepLayout, load_records, run_sweep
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


def test_a_deadline_admits_a_cell_only_when_its_estimate_ends_by_it() -> None:
    times = StageTimes.from_records([_record("button-press", "oracle", 0, {"policy": 1800.0}),
                                     _record("button-press", "pt", 0, {"shared reward": 240.0}, algo=None)])
    cell = PipelineConfig(task="button-press", model="pt", preset="cpu", seed=1)
    deadline = Deadline(until=10_000.0, times=times)
    assert deadline.fits(cell, reward_pending=True, now=10_000.0 - 2040.0)
    assert not deadline.fits(cell, reward_pending=True, now=10_000.0 - 2039.0)
    assert deadline.fits(cell, reward_pending=False, now=10_000.0 - 2039.0)  # its reward model is trained already
    unknown = PipelineConfig(task="window-close", model="mr", preset="cpu", stage="reward")
    assert deadline.fits(unknown, reward_pending=True, now=9_999.0)  # no estimate: not judged


def _finished(cell) -> dict:
    return {"cell_id": cell.cell_id, "status": "done", "config": cell.config.to_dict(),
            "result": {"config": cell.config.to_dict(), "eval": {"score": 50.0}}, "timings": {}}


def _timed_record(cell, reward_s: float, policy_s: float) -> dict:
    """A finished record of `cell` whose reward model and IQL took these seconds."""
    record = _finished(cell)
    record["result"]["policy_config"] = {"algo": "iql", "steps": cell.config.policy_steps}
    record["timings"] = {"machine": "AMD EPYC, 2 cores",
                         "stages": {"shared reward": {"seconds": reward_s}, "policy": {"seconds": policy_s}}}
    return record


def test_a_runner_with_a_deadline_defers_the_cells_that_would_end_after_it_and_a_later_call_runs_them(
        button_press, tmp_path, monkeypatch) -> None:
    spec = tiny_spec(button_press, [{"model": ["mr", "pt"]}], seeds=[0, 1])
    cells = resolve_cells(spec)
    past = {c.config.model: c for c in cells if c.config.seed == 1}  # their records: MR quick, PT slow
    (tmp_path / "past" / "results").mkdir(parents=True)
    for model, (reward_s, policy_s) in {"mr": (100.0, 200.0), "pt": (5000.0, 200.0)}.items():
        (tmp_path / "past" / "results" / f"{past[model].cell_id}.json").write_text(
            json.dumps(_timed_record(past[model], reward_s, policy_s)))
    todo = [c for c in cells if c.config.seed == 0]
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.config.model) or
                        _finished(cell))
    until = sweep_module.time.time() + 1000.0  # MR's 300 s fit, PT's 5200 s do not
    summary = run_sweep(spec, todo, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet,
                        reuse=[tmp_path / "past"], until=until)
    pt = next(c for c in todo if c.config.model == "pt")
    assert ran == ["mr"] and summary.deferred == [pt.cell_id] and summary.failed == []
    assert not SweepLayout(tmp_path / "sw").result(pt.cell_id).exists()
    assert load_records(tmp_path / "sw", "failures") == []
    later = run_sweep(spec, todo, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet,
                      reuse=[tmp_path / "past"], until=until + 5000.0)
    assert ran == ["mr", "pt"] and later.done == [pt.cell_id] and later.skipped == 1 and later.deferred == []


def test_until_takes_a_clock_time_today_or_a_date_and_refuses_a_past_or_unreadable_time() -> None:
    now = datetime.datetime(2026, 12, 24, 10, 0, tzinfo=datetime.UTC)
    assert parse_until("12:30", now) == datetime.datetime(2026, 12, 24, 12, 30, tzinfo=datetime.UTC
                                                          ).timestamp()
    assert parse_until("2026-12-25T06:00", now) == now.timestamp() + 20 * 3600
    assert parse_until("2026-12-24T12:00+01:00", now) == now.timestamp() + 3600
    with pytest.raises(PrefMoEError, match=r"--until 09:30: that time has passed .* e\.g\. 2026-12-25T09:30"):
        parse_until("09:30", now)
    for bad in ("noon", "25:00", "12:3x", "2026-13-01T00:00"):
        with pytest.raises(PrefMoEError, match=f"--until {re.escape(bad)}: not a time"):
            parse_until(bad, now)


def test_bench_with_a_past_until_stops_before_running_anything(button_press, tmp_path) -> None:
    path = tmp_path / "spec.json"
    spec = tiny_spec(button_press, [{"model": "mr"}])
    path.write_text(json.dumps({"name": "tiny", "defaults": spec.defaults, "grids": list(spec.grids)}))
    with pytest.raises(PrefMoEError, match="--until 2000-01-01T00:00: that time has passed"):
        run_spec_command(str(path), ["--out", str(tmp_path / "sw"), "--preset", "smoke", "--until",
                                     "2000-01-01T00:00"])
    assert not (tmp_path / "sw").exists()
