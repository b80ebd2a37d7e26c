"""Sweeps: one atomic result per cell, reruns skip finished cells, failures and missing data are recorded, and
the Ray backend writes the same results as the local one."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from prefmoe import __version__
from prefmoe.atomic import write_json
from prefmoe.cli.sweep import run_spec_command
from prefmoe.data.locate import DataLocator, cache_path
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.experiments import sweep as sweep_module
from prefmoe.experiments.pipeline import data_recipe, policy_config, reward_settings
from prefmoe.experiments.spec import load_spec, parse_spec, resolve_cells, reward_id
from prefmoe.experiments.sweep import load_records, run_sweep
from tests.experiments.pipeline_fixtures import local_locator, quiet, tiny_spec


def test_sweep_writes_one_result_per_cell_and_a_rerun_runs_nothing(button_press, tmp_path):
    spec = tiny_spec(button_press, [{"model": ["mr", "bc"]}, {"task": "antmaze-medium-play", "model": "mr",
                                                           "dataset": None}])
    cells = resolve_cells(spec)
    first = run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    assert len(first.done) == 2 and first.failed == [] and len(first.missing) == 1
    results = load_records(tmp_path / "sw", "results")
    assert {r["config"]["model"] for r in results} == {"mr", "bc"}
    assert all(r["result"]["eval"]["metric"] == "success_rate" for r in results)
    assert all(r["timings"]["machine"].endswith("cores") for r in results)  # every timing names its machine
    assert (tmp_path / "sw" / ".gitignore").read_text().startswith("# Written by prefmoe")
    # an older runner's .gitignore is brought up to date; one of the user's own is left as it is
    from prefmoe.experiments.sweep import GITIGNORE

    (tmp_path / "sw" / ".gitignore").write_text(GITIGNORE.replace("*.hdf5.*\n", ""))
    run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    assert (tmp_path / "sw" / ".gitignore").read_text() == GITIGNORE
    (tmp_path / "sw" / ".gitignore").write_text("mine\n")
    run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    assert (tmp_path / "sw" / ".gitignore").read_text() == "mine\n"
    missing = load_records(tmp_path / "sw", "missing")
    assert "prefmoe data build antmaze-medium-play" in missing[0]["reason"]
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "sw" / "results").iterdir()}
    second = run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    assert second.skipped == 2 and second.done == [] and len(second.missing) == 1
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "sw" / "results").iterdir()} == before


def test_a_failing_cell_is_recorded_and_the_sweep_goes_on(button_press, tmp_path):
    spec = tiny_spec(button_press, [{"model": "mr", "stage": "reward"},
                                {"model": "mr", "stage": "reward", "dataset": str(tmp_path / "nope.hdf5")}])
    summary = run_sweep(spec, resolve_cells(spec), tmp_path / "sw", local_locator(tmp_path), progress=False,
                        write=quiet)
    assert len(summary.done) == 1 and len(summary.failed) == 1
    failure = load_records(tmp_path / "sw", "failures")[0]
    assert "no such file" in failure["error"] and failure["status"] == "failed"


def test_a_killed_sweep_keeps_its_finished_cells_and_resumes_with_the_rest(button_press, tmp_path, monkeypatch):
    spec = tiny_spec(button_press, [{"model": ["mr", "pt"], "stage": "reward"}])
    cells = resolve_cells(spec)
    real = sweep_module.run_cell
    calls: list[str] = []

    def killed_on_second(cell, root, locator):
        calls.append(cell.cell_id)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(cell, root, locator)

    monkeypatch.setattr(sweep_module, "run_cell", killed_on_second)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    monkeypatch.setattr(sweep_module, "run_cell", real)
    assert [r["cell_id"] for r in load_records(tmp_path / "sw", "results")] == [calls[0]]
    resumed = run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    assert resumed.skipped == 1 and resumed.done == [calls[1]]


def test_ray_backend_writes_the_same_results_as_local_except_timings(button_press, tmp_path):
    ray = pytest.importorskip("ray")
    spec = tiny_spec(button_press, [{"model": "mr"}, {"model": "prefmoe", "stage": "reward"}])
    cells = resolve_cells(spec)
    run_sweep(spec, cells, tmp_path / "local", local_locator(tmp_path), progress=False, write=quiet)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        summary = run_sweep(spec, cells, tmp_path / "ray", local_locator(tmp_path), backend="ray", progress=False,
                            write=quiet)
    finally:
        ray.shutdown()
    assert len(summary.done) == 2
    for cell in cells:
        local = json.loads((tmp_path / "local" / "results" / f"{cell.cell_id}.json").read_text())
        remote = json.loads((tmp_path / "ray" / "results" / f"{cell.cell_id}.json").read_text())
        assert local.pop("timings") != {} and remote.pop("timings") != {}
        assert local == remote


def test_bench_spec_command_with_an_unknown_spec_raises_a_one_line_error(tmp_path):
    with pytest.raises(PrefMoEError, match="neither a spec name"):
        run_spec_command("no-such-spec", ["--out", str(tmp_path / "x")])


def test_bench_spec_command_lists_cells_with_their_state(button_press, tmp_path, capsys):
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps({"defaults": tiny_spec(button_press).defaults, "grids": [{"model": ["mr", "pt"]}]}))
    assert run_spec_command(str(path), ["--out", str(tmp_path / "sw"), "--preset", "smoke", "--list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("todo") for line in lines)


def test_bench_list_says_missing_for_a_cell_whose_dataset_is_not_here(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PREFMOE_DATA", str(tmp_path / "empty"))
    monkeypatch.setenv("PREFMOE_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps({"defaults": {"task": "hopper-medium-replay", "threads": 1, "device": "cpu"},
                                "grids": [{"model": ["mr", "bc"]}]}))
    assert run_spec_command(str(path), ["--out", str(tmp_path / "sw"), "--preset", "smoke", "--list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("missing") for line in lines)


def test_bench_spec_command_runs_a_spec_file_and_a_second_call_reruns_nothing(button_press, tmp_path, capsys,
                                                                             monkeypatch):
    monkeypatch.setenv("PREFMOE_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps({"name": "tiny", "defaults": tiny_spec(button_press).defaults,
                                "grids": [{"model": "mr"}]}))
    argv = ["--out", str(tmp_path / "sw"), "--preset", "smoke", "--stage", "reward", "--set", "pairs=30", "--quiet"]
    assert run_spec_command(str(path), argv) == 0
    assert "0 already done, 1 run now" in capsys.readouterr().out
    assert run_spec_command(str(path), argv) == 0
    assert "1 already done, 0 run now" in capsys.readouterr().out
    record = load_records(tmp_path / "sw", "results")[0]
    assert record["config"]["pairs"] == 30 and record["config"]["stage"] == "reward"


def test_register_spec_runner_adds_packaged_specs_and_a_spec_path_subcommand_to_a_bench_parser(tmp_path, capsys):
    import argparse

    from prefmoe.cli.sweep import register_spec_runner

    parser = argparse.ArgumentParser(prog="prefmoe bench")
    register_spec_runner(parser.add_subparsers(dest="bench_command"))
    args = parser.parse_args(["table1", "--out", str(tmp_path), "--seeds", "0", "--tasks", "door-open", "--list"])
    assert args.func(args) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 11  # 8 reward models + oracle, zero, BC
    args = parser.parse_args(["spec", "noise", "--out", str(tmp_path), "--seeds", "0", "--tasks",
                              "hopper-medium-replay", "--models", "mr", "--list"])
    assert args.func(args) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 4  # four flip rates


def test_a_cell_held_by_another_runner_is_left_to_it_and_not_recorded_as_failed(button_press, tmp_path):
    spec = tiny_spec(button_press, [{"model": "mr", "stage": "reward"}], seeds=[0, 1])
    cells = resolve_cells(spec)
    held = cells[0]
    lock = tmp_path / "sw" / "cells" / held.cell_id / ".lock"
    lock.parent.mkdir(parents=True)
    lock.write_text(json.dumps({"host": "another-machine", "pid": 1}))
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    assert [sweep_module.cell_state(layout, c) for c in cells] == ["running", "todo"]  # what --list says
    summary = run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    assert summary.elsewhere == [held.cell_id] and len(summary.done) == 1 and summary.failed == []
    assert load_records(tmp_path / "sw", "failures") == [] and lock.exists()
    assert [sweep_module.cell_state(layout, c) for c in cells] == ["running", "done"]
    lock.unlink()  # that runner is gone: the next call runs the cell
    again = run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=quiet)
    assert again.done == [held.cell_id] and again.skipped == 1 and again.elsewhere == []


def test_a_sweep_folder_ignores_its_large_files_for_git(tmp_path):
    """The folder can live in a repository: checkpoints, pools and relabeled datasets stay out, records go in."""
    import subprocess

    from prefmoe.experiments.sweep import GITIGNORE, SweepLayout

    root = tmp_path / "sweep"
    (root / "cells" / "c" / "policy" / "checkpoints").mkdir(parents=True)
    (root / "results").mkdir()
    (root / ".gitignore").write_text(GITIGNORE)
    kept = [root / "results" / "c.json", root / "cells" / "c" / "policy" / "metrics.csv",
            root / "cells" / "c" / "log.txt", root / "cells" / "c" / "policy" / "policy.json"]
    dropped = [root / "cells" / "c" / "policy" / "checkpoints" / "latest.json",
               root / "cells" / "c" / "policy" / "policy.safetensors", root / "cells" / "c" / "relabeled.hdf5",
               root / "cells" / "c" / "pool.safetensors", root / "cells" / "c" / ".lock",
               root / "cells" / "c" / "relabeled.hdf5.stale", root / "cells" / "c" / "relabeled.hdf5.corrupt-2"]
    for path in kept + dropped:
        path.write_text("x")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    listed = subprocess.run(["git", "-C", str(tmp_path), "ls-files", "--others", "--exclude-standard"],
                            check=True, capture_output=True, text=True).stdout.split()
    assert sorted(listed) == sorted(str(p.relative_to(tmp_path)) for p in kept + [root / ".gitignore"])
    assert SweepLayout(root).result("c") == kept[0]


def _cells_without_data(tmp_path: Path, stage: str = "all"):
    spec = parse_spec({"name": "tiny", "defaults": {"task": "button-press", "dataset": str(tmp_path / "d.hdf5"),
                                                     "preset": "smoke", "threads": 1, "device": "cpu",
                                                     "stage": stage},
                       "grids": [{"model": ["mr", "pt"]}]})
    return spec, resolve_cells(spec)


def _record(cell, stage: str = "all") -> dict:
    part = {"eval": {"score": 50.0}} if stage == "all" else {"reward": {"gt_accuracy": 0.7}}
    return {"cell_id": cell.cell_id, "status": "done", "config": cell.config.to_dict(),
            "result": {"config": cell.config.to_dict(), **part}, "timings": {}}


@pytest.mark.parametrize("damage", ["truncated", "empty object", "a list", "no result", "no eval", "status failed",
                                    "another cell's"])
def test_a_damaged_or_incomplete_result_record_is_not_reused_and_the_cell_runs_again(tmp_path, monkeypatch,
                                                                                     damage):
    spec, cells = _cells_without_data(tmp_path)
    good, bad = cells
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    (tmp_path / "sw" / "results").mkdir(parents=True)
    layout.result(good.cell_id).write_text(json.dumps(_record(good)))
    record = _record(bad)
    text = {"truncated": json.dumps(record)[:40], "empty object": "{}", "a list": "[]",
            "no result": json.dumps({k: v for k, v in record.items() if k != "result"}),
            "no eval": json.dumps({**record, "result": {"config": {}}}),
            "status failed": json.dumps({**record, "status": "failed"}),
            "another cell's": json.dumps(_record(good))}[damage]
    layout.result(bad.cell_id).write_text(text)
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell))
    messages: list[str] = []
    summary = run_sweep(spec, cells, tmp_path / "sw", local_locator(tmp_path), progress=False, write=messages.append)
    assert ran == [bad.cell_id] and summary.skipped == 1 and summary.done == [bad.cell_id]
    assert any(f"{bad.cell_id}.json" in m and "running the cell again" in m for m in messages)
    assert json.loads(layout.result(bad.cell_id).read_text()) == _record(bad)


def test_a_complete_record_of_a_reward_stage_cell_needs_no_eval(tmp_path):
    _, cells = _cells_without_data(tmp_path, stage="reward")
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    (tmp_path / "sw" / "results").mkdir(parents=True)
    layout.result(cells[0].cell_id).write_text(json.dumps(_record(cells[0], stage="reward")))
    assert sweep_module.is_finished(layout, cells[0])
    assert not sweep_module.is_finished(layout, cells[1])


@pytest.mark.parametrize(("text", "needle"), [
    ("{}", "not a complete result record (no cell_id, status, config, result)"),
    ("{\"cell_id\": \"x\", \"status\": \"done\", \"config\": {}, \"result\": {}}", "its config names no task"),
    ("not json", "not valid JSON"),
])
def test_loading_a_damaged_result_record_names_the_file(tmp_path, text, needle):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "c.json").write_text(text)
    with pytest.raises(PrefMoEError, match=rf"results/c.json: .*{re.escape(needle)}.*delete it to rerun that cell"):
        load_records(tmp_path, "results")


def test_spec_json_lists_the_cells_of_every_call_so_runners_with_different_filters_add_up(tmp_path):
    spec = parse_spec({"name": "tiny", "defaults": {"task": "antmaze-medium-play", "preset": "smoke", "threads": 1,
                                                     "device": "cpu"},
                       "grids": [{"model": ["mr", "pt"]}], "seeds": [0, 1]})
    cells = resolve_cells(spec)
    ids = [c.cell_id for c in cells]
    root = tmp_path / "sw"
    root.mkdir()
    (root / "spec.json").write_text("{not json")  # a damaged list is started afresh, not fatal
    run_sweep(spec, cells[2:], root, local_locator(tmp_path), progress=False, write=quiet)
    run_sweep(spec, cells[:2], root, local_locator(tmp_path), progress=False, write=quiet)
    run_sweep(spec, cells[1:3], root, local_locator(tmp_path), progress=False, write=quiet)
    assert json.loads((root / "spec.json").read_text())["cells"] == ids[2:] + ids[:2]


def test_a_rerun_that_names_no_tasks_resumes_the_folder_s_cells_instead_of_widening_to_the_whole_spec(
        tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PREFMOE_DATA", str(tmp_path / "empty"))
    monkeypatch.setenv("PREFMOE_CACHE", str(tmp_path / "cache"))
    spec = {"name": "tiny", "defaults": {"preset": "smoke", "threads": 1, "device": "cpu"},
            "grids": [{"task": ["antmaze-medium-play", "hopper-medium-replay"], "model": ["mr", "pt"]}],
            "seeds": [0, 1]}
    path, out = tmp_path / "tiny.json", str(tmp_path / "sw")
    path.write_text(json.dumps(spec))
    # two calls ask for one cell each; without data the cells are recorded as missing
    for argv in (["--tasks", "antmaze-medium-play", "--models", "mr", "--seeds", "0"],
                 ["--tasks", "hopper-medium-replay", "--models", "pt", "--seeds", "1"]):
        run_spec_command(str(path), ["--out", out, "--quiet", *argv])
    capsys.readouterr()

    def listed(*argv: str) -> tuple[list[str], str]:
        assert run_spec_command(str(path), ["--out", out, "--list", *argv]) == 0
        captured = capsys.readouterr()
        return [line.split()[1].rsplit("--", 1)[0] for line in captured.out.strip().splitlines()], captured.err

    cells, err = listed()  # exactly the two cells, not the 8 of the spec nor the 8 of their axes' product
    assert cells == ["antmaze-medium-play--mr--s0", "hopper-medium-replay--pt--s1"]
    assert "resuming the 2 cells" in err
    written = json.loads((tmp_path / "sw" / "spec.json").read_text())
    write_json(tmp_path / "sw" / "spec.json", {**written, "cells": []})  # a list that predates some records
    assert listed()[0] == cells  # the records in missing/ still count
    cells, err = listed("--models", "mr")  # a named axis: the others take the folder's values
    assert cells == ["antmaze-medium-play--mr--s0", "antmaze-medium-play--mr--s1", "hopper-medium-replay--mr--s0",
                     "hopper-medium-replay--mr--s1"]
    assert "--tasks antmaze-medium-play hopper-medium-replay; --seeds 0 1" in err
    assert len(listed("--tasks", "hopper-medium-replay", "--seeds", "0")[0]) == 2
    with pytest.raises(PrefMoEError, match="none of the 8 cells of these settings is among the folder's 2"):
        run_spec_command(str(path), ["--out", out, "--list", "--set", "pairs=31"])
    path.write_text(json.dumps({**spec, "name": "other"}))  # another spec's call into the folder: its whole grid
    cells, err = listed()
    assert len(cells) == 8 and err == ""


def _door_open_cells_made_from_an_old_and_the_current_recipe(tmp_path: Path, models: list[str]):
    """(spec, old cell, current cell, layout, dataset path per cell id): door-open cells whose records (and cell
    folders) name a dataset of an old recipe and of the current one."""
    spec = parse_spec({"name": "tiny", "defaults": {"task": "door-open", "preset": "smoke", "threads": 1,
                                                     "device": "cpu"}, "grids": [{"model": models}]})
    old, current = resolve_cells(spec)
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    paths = {}
    for cell, used in ((old, "0ld0recipe"), (current, data_recipe(get_task("door-open")))):
        paths[cell.cell_id] = str(cache_path(tmp_path, "door-open", used, 0))
        record = _record(cell)
        record["result"]["dataset"] = {"path": paths[cell.cell_id]}
        write_json(layout.result(cell.cell_id), record)
        write_json(layout.cell_dir(cell.cell_id) / "config.json", {"made": used})
    return spec, old, current, layout, paths


def test_a_record_made_from_another_dataset_recipe_is_set_aside_and_the_cell_runs_again(tmp_path, monkeypatch):
    spec, old, current, layout, _ = _door_open_cells_made_from_an_old_and_the_current_recipe(tmp_path,
                                                                                             ["oracle", "bc"])
    assert not sweep_module.is_finished(layout, old) and sweep_module.is_finished(layout, current)
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell))
    messages: list[str] = []
    summary = run_sweep(spec, [old, current], tmp_path / "sw", local_locator(tmp_path), progress=False,
                        write=messages.append)
    assert ran == [old.cell_id] and summary.skipped == 1
    kept = layout.stale_dir(old.cell_id, "0ld0recipe")
    assert json.loads((kept / f"{old.cell_id}.json").read_text())["result"]["dataset"]["path"].endswith(
        "door-open--0ld0recipe--seed0--v0.1.0.hdf5".replace("0.1.0", __version__))
    assert json.loads((kept / "cells" / "config.json").read_text()) == {"made": "0ld0recipe"}
    assert any("set aside" in m and old.cell_id in m for m in messages)
    assert json.loads(layout.result(old.cell_id).read_text()) == _record(old)  # the rerun's record


def test_a_shared_reward_folder_trained_on_another_dataset_recipe_goes_with_its_stale_record(tmp_path,
                                                                                             monkeypatch):
    spec, old, current, layout, paths = _door_open_cells_made_from_an_old_and_the_current_recipe(tmp_path,
                                                                                                 ["pt", "mr"])
    for cell in (old, current):
        write_json(layout.reward_dir(reward_id(cell.config)) / "reward" / "config.json",
                   {**reward_settings(cell.config), "dataset": paths[cell.cell_id]})
    assert sweep_module.stale_reward_folder(layout, old)[0] == "0ld0recipe"
    assert sweep_module.stale_reward_folder(layout, current) is None
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell))
    messages: list[str] = []
    run_sweep(spec, [old, current], tmp_path / "sw", local_locator(tmp_path), progress=False, write=messages.append)
    assert ran == [old.cell_id]
    kept = layout.stale_dir(reward_id(old.config), "0ld0recipe")
    assert json.loads((kept / "rewards" / "reward" / "config.json").read_text())["dataset"].endswith(
        f"door-open--0ld0recipe--seed0--v{__version__}.hdf5")
    assert not layout.reward_dir(reward_id(old.config)).exists()  # the rerun trains on the current data
    assert layout.reward_dir(reward_id(current.config)).is_dir()
    assert any("trained on dataset recipe 0ld0recipe" in m for m in messages)


def test_a_record_whose_dataset_file_now_holds_other_data_is_set_aside_with_its_reward_folder(button_press,
                                                                                               tmp_path, monkeypatch):
    import shutil

    from prefmoe.data.hdf5 import save_hdf5
    from prefmoe.data.locate import load_dataset

    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(button_press, data / "button-press.hdf5")  # found in the search path, as ../shared/data's files are
    locator = DataLocator(search_path=(data,), cache_dir=tmp_path / "cache")
    spec = parse_spec({"name": "tiny", "defaults": {"task": "button-press", "preset": "smoke", "threads": 1,
                                                     "device": "cpu"}, "grids": [{"model": ["oracle", "pt"]}]})
    cells = resolve_cells(spec)
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    made_from = load_dataset(data / "button-press.hdf5").fingerprint()
    for cell in cells:
        record = _record(cell)
        record["result"]["dataset"] = {"path": str(data / "button-press.hdf5"), "fingerprint": made_from}
        write_json(layout.result(cell.cell_id), record)
    write_json(layout.reward_dir(reward_id(cells[1].config)) / "reward" / "config.json", {"made": made_from})
    assert [sweep_module.cell_state(layout, c, locator) for c in cells] == ["done", "done"]
    old = load_dataset(data / "button-press.hdf5")
    save_hdf5(old.with_rewards(old.rewards + 1.0), data / "button-press.hdf5")  # rebuilt in place
    assert [sweep_module.cell_state(layout, c, locator) for c in cells] == ["stale", "stale"]
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell))
    messages: list[str] = []
    run_sweep(spec, cells, layout.root, locator, progress=False, write=messages.append)
    assert ran == [c.cell_id for c in cells]
    kept = {p.name: p for p in (layout.root / "stale").iterdir()}
    assert set(kept) == {f"{c.cell_id}--data-{made_from}" for c in cells}
    pt = kept[f"{cells[1].cell_id}--data-{made_from}"]
    assert json.loads((pt / "rewards" / "reward" / "config.json").read_text()) == {"made": made_from}
    assert not layout.reward_dir(reward_id(cells[1].config)).exists()  # the reward model trains on the new data
    assert any("now holds other data" in m for m in messages)
    # a copy of such a record in another sweep folder is not reused either
    other = sweep_module.SweepLayout(tmp_path / "other")
    record = _record(cells[0])
    record["result"]["dataset"] = {"path": str(data / "button-press.hdf5"), "fingerprint": made_from}
    write_json(other.result(cells[0].cell_id), record)
    assert sweep_module.reusable_record(cells[0], [other.root]) is not None  # without a locator: not judged
    assert sweep_module.reusable_record(cells[0], [other.root], locator) is None


def test_a_dataset_the_pipeline_builds_into_the_cache_is_judged_by_its_recipe_not_its_bits(button_press, tmp_path):
    """A rebuild on another CPU may differ in the last bits of its floats: that must not make every record stale."""
    import shutil

    locator = DataLocator(search_path=(), cache_dir=tmp_path / "cache")
    spec = parse_spec({"name": "tiny", "defaults": {"task": "button-press", "preset": "smoke", "threads": 1,
                                                     "device": "cpu"}, "grids": [{"model": "oracle"}]})
    [cell] = resolve_cells(spec)
    path = cache_path(tmp_path / "cache", "button-press", data_recipe(get_task("button-press")), 0)
    path.parent.mkdir(parents=True)
    shutil.copy(button_press, path)
    record = _record(cell)
    record["result"]["dataset"] = {"path": str(path), "fingerprint": "0" * 16}  # not this file's content
    assert sweep_module.stale_data(record, cell, locator) is None
    assert sweep_module.stale_reason(record, cell, locator) is None


def _trained_with(cell, **changes) -> dict:
    record = _record(cell)
    now = policy_config(cell.config, get_task(cell.config.task)).to_dict()
    record["result"]["policy_config"] = {**now, **changes}
    return record


def test_a_record_whose_policy_trained_with_other_preset_settings_is_set_aside_and_runs_again(tmp_path,
                                                                                          monkeypatch):
    spec = parse_spec({"name": "tiny", "defaults": {"task": "antmaze-medium-play", "preset": "smoke", "threads": 1,
                                                     "device": "cpu"},
                       "grids": [{"model": ["oracle", "zero", "bc", "mr"]}]})
    changed, same, intervals, unjudged = resolve_cells(spec)
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    records = {changed: _trained_with(changed, steps=123, beta=1.5),  # a preset changed since it ran
               same: _trained_with(same),
               intervals: _trained_with(intervals, log_every=7, checkpoint_every=9),  # change no number
               unjudged: _record(unjudged)}  # made before records carried the config: cannot be judged
    for cell, record in records.items():
        write_json(layout.result(cell.cell_id), record)
        write_json(layout.cell_dir(cell.cell_id) / "config.json", {"cell": cell.cell_id})
    problem = sweep_module.record_problem(records[changed], "results", changed)
    assert problem is not None and "steps=123" in problem and "beta=1.5" in problem
    assert [sweep_module.is_finished(layout, c) for c in (changed, same, intervals, unjudged)] == [False, True,
                                                                                                   True, True]
    assert [sweep_module.cell_state(layout, c) for c in (changed, same)] == ["stale", "done"]  # what --list says
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell))
    monkeypatch.setattr(sweep_module, "missing_reason", lambda config, locator: None)
    messages: list[str] = []
    summary = run_sweep(spec, [changed, same, intervals, unjudged], tmp_path / "sw", local_locator(tmp_path),
                        progress=False, write=messages.append)
    assert ran == [changed.cell_id] and summary.skipped == 3
    [kept] = (tmp_path / "sw" / "stale").iterdir()
    assert kept.name.startswith(f"{changed.cell_id}--policy-")
    assert json.loads((kept / f"{changed.cell_id}.json").read_text()) == records[changed]
    assert json.loads((kept / "cells" / "config.json").read_text()) == {"cell": changed.cell_id}
    assert any("set aside" in m and "steps=123" in m for m in messages)
    # a copy from another sweep is judged the same way: the stale record is not reused
    other = sweep_module.SweepLayout(tmp_path / "other")
    write_json(other.result(changed.cell_id), records[changed])
    assert sweep_module.reuse_record(sweep_module.SweepLayout(tmp_path / "third"), changed, [other.root]) is None


def _reward_trained_with(cell, **changes) -> dict:
    record = _record(cell, cell.config.stage)
    now = reward_settings(cell.config)
    record["result"]["reward_settings"] = {part: {**values, **changes.get(part, {})} for part, values in now.items()}
    return record


def test_a_record_whose_reward_model_trained_with_other_settings_is_set_aside_with_its_reward_folder(tmp_path,
                                                                                                   monkeypatch):
    spec = parse_spec({"name": "tiny", "defaults": {"task": "antmaze-medium-play", "preset": "smoke", "threads": 1,
                                                     "device": "cpu", "stage": "reward"},
                       "grids": [{"model": ["pt", "prefmoe", "mr", "prefmmt"]}]})
    changed, same, uncompared, unjudged = resolve_cells(spec)
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    records = {changed: _reward_trained_with(changed, train_config={"epochs": 123}, model_config={"inter_layers": 9}),
               same: _reward_trained_with(same),
               uncompared: _reward_trained_with(uncompared, train_config={"checkpoint_every": 7,
                                                                          "eval_batch_size": 3}),
               unjudged: _record(unjudged, "reward")}  # made before records carried the settings: not judged
    for cell, record in records.items():
        write_json(layout.result(cell.cell_id), record)
        write_json(layout.cell_dir(cell.cell_id) / "config.json", {"cell": cell.cell_id})
        write_json(layout.reward_dir(reward_id(cell.config)) / "config.json", {"reward": cell.cell_id})
    problem = sweep_module.record_problem(records[changed], "results", changed)
    assert problem is not None and "train_config.epochs=123" in problem and "model_config.inter_layers=9" in problem
    assert [sweep_module.cell_state(layout, c) for c in (changed, same, uncompared, unjudged)] == [
        "stale", "done", "done", "done"]
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell, "reward"))
    monkeypatch.setattr(sweep_module, "missing_reason", lambda config, locator: None)
    messages: list[str] = []
    summary = run_sweep(spec, list(records), tmp_path / "sw", local_locator(tmp_path), progress=False,
                        write=messages.append)
    assert ran == [changed.cell_id] and summary.skipped == 3
    [kept] = (tmp_path / "sw" / "stale").iterdir()
    assert kept.name.startswith(f"{changed.cell_id}--reward-")
    assert json.loads((kept / f"{changed.cell_id}.json").read_text()) == records[changed]
    assert json.loads((kept / "cells" / "config.json").read_text()) == {"cell": changed.cell_id}
    assert json.loads((kept / "rewards" / "config.json").read_text()) == {"reward": changed.cell_id}
    assert not layout.reward_dir(reward_id(changed.config)).exists()  # the rerun trains its model afresh
    assert layout.reward_dir(reward_id(same.config)).is_dir()
    assert any("set aside" in m and "train_config.epochs=123" in m for m in messages)


def test_a_shared_reward_folder_trained_with_other_settings_is_set_aside_before_its_cells_run(tmp_path,
                                                                                             monkeypatch):
    spec = parse_spec({"name": "tiny", "defaults": {"task": "antmaze-medium-play", "preset": "smoke", "threads": 1,
                                                     "device": "cpu"},
                       "grids": [{"model": ["pt", "mr"]}]})
    changed, same = resolve_cells(spec)
    layout = sweep_module.SweepLayout(tmp_path / "sw")
    for cell, epochs in ((changed, 77), (same, None)):
        settings = reward_settings(cell.config)
        run = {**settings, "train_config": {**settings["train_config"], "epochs": epochs or
                                            settings["train_config"]["epochs"]}}
        run["model_config"] = {**run["model_config"], "max_timestep": 999}  # the pool's field: not compared
        write_json(layout.reward_dir(reward_id(cell.config)) / "reward" / "config.json", run)
        write_json(layout.cell_dir(cell.cell_id) / "config.json", {"cell": cell.cell_id})  # unfinished cells
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell))
    monkeypatch.setattr(sweep_module, "missing_reason", lambda config, locator: None)
    messages: list[str] = []
    run_sweep(spec, [changed, same], tmp_path / "sw", local_locator(tmp_path), progress=False, write=messages.append)
    assert ran == [changed.cell_id, same.cell_id]
    [kept] = (tmp_path / "sw" / "stale").iterdir()
    assert kept.name.startswith(f"{reward_id(changed.config)}--reward-")
    assert json.loads((kept / "rewards" / "reward" / "config.json").read_text())["train_config"]["epochs"] == 77
    assert json.loads((kept / "cells" / "config.json").read_text()) == {"cell": changed.cell_id}
    assert layout.reward_dir(reward_id(same.config)).is_dir() and layout.cell_dir(same.cell_id).is_dir()
    assert any("trains again" in m and "train_config.epochs=77" in m for m in messages)
    # a record too old to carry its settings, made with a stale shared model, goes with it
    again = _record(changed)
    write_json(layout.result(changed.cell_id), again)
    write_json(layout.reward_dir(reward_id(changed.config)) / "reward" / "config.json",
               {**reward_settings(changed.config), "train_config": {"epochs": 78}})
    sweep_module.set_aside_stale(layout, changed, messages.append)
    assert not layout.result(changed.cell_id).exists()
    [moved] = [p for p in (tmp_path / "sw" / "stale").iterdir() if (p / f"{changed.cell_id}.json").exists()]
    assert json.loads((moved / "rewards" / "reward" / "config.json").read_text())["train_config"] == {"epochs": 78}


def test_table1_takes_its_reference_columns_from_the_headroom_sweep_without_running_them(tmp_path, monkeypatch):
    overrides = {"preset": "cpu", "threads": 1, "device": "cpu"}
    headroom = resolve_cells(load_spec("headroom"), overrides, tasks=["button-press"])
    table1 = resolve_cells(load_spec("table1"), overrides, tasks=["button-press"], seeds=[0])
    assert {c.cell_id for c in headroom} <= {c.cell_id for c in table1}  # same runs, same ids
    source = sweep_module.SweepLayout(tmp_path / "headroom-cpu")
    for cell in headroom:
        write_json(source.result(cell.cell_id), _record(cell))
    write_json(source.result(headroom[0].cell_id), {"cell_id": headroom[0].cell_id})  # damaged: not reused
    ran: list[str] = []
    monkeypatch.setattr(sweep_module, "run_cell", lambda cell, root, locator: ran.append(cell.cell_id) or
                        _record(cell))
    spec = load_spec("table1")
    summary = run_sweep(spec, table1, tmp_path / "t1", local_locator(tmp_path), progress=False, write=quiet,
                        reuse=[source.root])
    assert sorted(summary.reused) == sorted(c.cell_id for c in headroom[1:])
    assert sorted(ran) == sorted(c.cell_id for c in table1 if c.cell_id not in summary.reused)
    copied = json.loads((tmp_path / "t1" / "results" / f"{headroom[1].cell_id}.json").read_text())
    assert copied == {**_record(headroom[1]), "reused_from": "headroom-cpu"}
    again = run_sweep(spec, table1, tmp_path / "t1", local_locator(tmp_path), progress=False, write=quiet)
    assert again.skipped == len(table1) and again.done == [] and again.reused == []
    with pytest.raises(PrefMoEError, match="not a sweep folder"):
        run_sweep(spec, table1, tmp_path / "t1", local_locator(tmp_path), progress=False, write=quiet,
                  reuse=[tmp_path / "nope"])
