"""Every command on broken inputs and refused writes: one line on stderr naming the file, exit 2, no traceback,
nothing half-written left behind."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from prefmoe.cli.main import main
from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.prefs.csv_io import export_csv
from prefmoe.prefs.pool import PreferencePool
from prefmoe.rl.config import preset_config
from prefmoe.rl.policy_run import train_policy
from prefmoe.training.run import train_reward_model
from tests.experiments.report_fixtures import write_table_sweep
from tests.hostile.filesystems import (
    leftovers,
    needs_mount,
    needs_read_only,
    read_only_folder,
    small_filesystem,
)
from tests.hostile.toy_inputs import toy_dataset_and_pool
from tests.prefs.unirlhf_files import write_unirlhf
from tests.rl.conftest import _one_thread, hopper_random_dataset  # noqa: F401  (_one_thread: autouse here too)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Valid inputs of every command: datasets, a pool, a CSV, Uni-RLHF files, a reward run, a policy run, a spec
    and a sweep folder."""
    torch.set_num_threads(1)
    t = tmp_path_factory.mktemp("inputs")
    toy, ds, pool = toy_dataset_and_pool(t)
    pool.save(t / "p.pool")
    export_csv(PreferencePool.load(t / "p.pool"), t / "p.csv")
    write_unirlhf(t / "uni", ds, n=30, segment_len=8, teacher=False)
    train_reward_model(ds, t / "p.pool", model="mr", preset="smoke", out=t / "reward", device="cpu",
                       train_overrides={"epochs": 1})
    hopper = save_hdf5(hopper_random_dataset(600), t / "hopper.hdf5")
    train_policy(load_hdf5(hopper), t / "policy", preset_config("smoke", algo="iql", steps=20, seed=0, device="cpu"),
                 progress=False, eval_max_steps=50)
    (t / "spec.json").write_text(json.dumps({"name": "tiny", "defaults": {"task": "hopper-medium-replay",
                                                                           "model": "mr", "dataset": str(hopper)}}))
    write_table_sweep(t / "sweep")
    return {"dir": t, "toy": toy, "pool": t / "p.pool", "csv": t / "p.csv", "uni": t / "uni", "reward": t / "reward",
            "hopper": hopper, "policy": t / "policy", "spec": t / "spec.json", "sweep": t / "sweep"}


def _one_line_error(capsys: pytest.CaptureFixture[str], code: int, *needles: str) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("prefmoe: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    return err


# ----------------------------------------------------------------- damaged checkpoints in every command that reads one
def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _random(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[-17] ^= 0x08
    path.write_bytes(bytes(data))


def _empty(path: Path) -> None:
    path.write_bytes(b"")


DAMAGES: dict[str, tuple[str, Callable[[Path], None]]] = {
    "truncated safetensors": (".safetensors", _truncate), "random safetensors": (".safetensors", _random),
    "flipped byte": (".safetensors", _flip), "empty safetensors": (".safetensors", _empty),
    "truncated json": (".json", _truncate), "flipped json byte": (".json", _flip),
}


def _reward_commands(i: dict[str, Path], run: Path, out: Path) -> dict[str, list[str]]:
    return {
        "reward eval": ["reward", "eval", str(run), "--labels", str(i["pool"]), "--shuffles", "2"],
        "reward inspect": ["reward", "inspect", str(run), "--dataset", str(i["toy"]), "--out", str(out / "i.png")],
        "relabel": ["relabel", str(run), "--dataset", str(i["toy"]), "--out", str(out / "r.hdf5"), "--quiet"],
    }


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize("command", ["reward eval", "reward inspect", "relabel"])
def test_a_damaged_reward_checkpoint_is_one_line_naming_it(inputs, tmp_path, capsys, damage, command):
    run = tmp_path / "run"
    shutil.copytree(inputs["reward"], run)
    ext, harm = DAMAGES[damage]
    harm(run / "checkpoints" / f"best{ext}")
    code = main(_reward_commands(inputs, run, tmp_path)[command])
    _one_line_error(capsys, code, str(run / "checkpoints" / "best"))
    assert leftovers(tmp_path) == [] and not (tmp_path / "r.hdf5").exists() and not (tmp_path / "i.png").exists()


@pytest.mark.parametrize(("change", "needle"), [
    (lambda c: c.update(act_dim="NaN"), "config.json: does not match its checkpoint"),
    (lambda c: c.update(obs_dim=""), "config.json: obs_dim is '', but the dataset the run trained on"),
    (lambda c: c.update(model_config=[1]), "not a reward-model run"),
    (lambda c: c["model_config"].update(width="wide"), "invalid width = 'wide' (width must be an integer)"),
    (lambda c: c.update(act_dim=float("inf")), "config.json: does not match its checkpoint"),
    (lambda c: c["model_config"].update(mr_layers=2**63), "config.json: does not match its checkpoint"),
])
def test_a_reward_run_whose_config_holds_values_of_another_kind_is_one_line(inputs, tmp_path, capsys, change, needle):
    run = tmp_path / "run"
    shutil.copytree(inputs["reward"], run)
    config = json.loads((run / "config.json").read_text())
    change(config)
    (run / "config.json").write_text(json.dumps(config))
    _one_line_error(capsys, main(["reward", "eval", str(run), "--labels", str(inputs["pool"])]), needle)


@pytest.mark.parametrize("change", [lambda c: c.update(task=5), lambda c: c["config"].update(steps="many")])
def test_a_policy_run_whose_config_holds_values_of_another_kind_is_one_line(inputs, tmp_path, capsys, change):
    run = tmp_path / "run"
    shutil.copytree(inputs["policy"], run)
    config = json.loads((run / "config.json").read_text())
    change(config)
    (run / "config.json").write_text(json.dumps(config))
    _one_line_error(capsys, main(["policy", "eval", str(run), "--episodes", "1"]), str(run), "not a policy run")


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_policy_checkpoint_is_one_line_naming_it(inputs, tmp_path, capsys, damage):
    run = tmp_path / "run"
    shutil.copytree(inputs["policy"], run)
    ext, harm = DAMAGES[damage]
    harm(run / f"policy{ext}")
    _one_line_error(capsys, main(["policy", "eval", str(run), "--episodes", "1"]), str(run / "policy"))


@pytest.mark.parametrize("name", ["config.json", "result.json", "checkpoints/latest.json"])
def test_a_truncated_policy_run_file_is_one_line_naming_it(inputs, tmp_path, capsys, name):
    run = tmp_path / "run"
    shutil.copytree(inputs["policy"], run)
    if name.startswith("checkpoints/"):
        (run / "result.json").unlink()  # an unfinished run: resuming it reads the checkpoint
    _truncate(run / name)
    code = main(["policy", "train", "--dataset", str(inputs["hopper"]), "--out", str(run), "--preset", "smoke",
                 "--steps", "20", "--quiet"])
    _one_line_error(capsys, code, str(run / name).removesuffix(".json"))


@pytest.mark.parametrize("name", ["config.json", "summary.json"])
def test_a_truncated_reward_run_file_is_one_line_naming_it(inputs, tmp_path, capsys, name):
    run = tmp_path / "run"
    shutil.copytree(inputs["reward"], run)
    _truncate(run / name)
    code = main(["reward", "train", "--dataset", str(inputs["toy"]), "--labels", str(inputs["pool"]), "--out",
                 str(run), "--model", "mr", "--preset", "smoke", "--epochs", "1", "--device", "cpu", "--quiet"])
    _one_line_error(capsys, code, str(run / name))


# ----------------------------------------------------------------- run-type mix-ups
@pytest.mark.parametrize(("command", "needle"), [
    (lambda i: ["policy", "eval", str(i["reward"])], "not a policy run"),
    (lambda i: ["reward", "eval", str(i["policy"]), "--labels", str(i["pool"])], "not a reward-model run"),
    (lambda i: ["reward", "inspect", str(i["policy"]), "--dataset", str(i["toy"]), "--out", "x.png"],
     "not a reward-model run"),
    (lambda i: ["relabel", str(i["policy"]), "--dataset", str(i["toy"]), "--out", "x.hdf5"],
     "not a reward-model run"),
    (lambda i: ["labels", "info", str(i["reward"] / "checkpoints" / "best.safetensors")], "not a prefmoe pool"),
    (lambda i: ["labels", "info", str(i["toy"])], "not a readable pool file"),
    (lambda i: ["policy", "eval", str(i["dir"])], "not a policy run"),
    (lambda i: ["report", str(i["reward"])], "not a sweep folder"),
])
def test_a_file_or_run_of_another_kind_is_one_line(inputs, capsys, command, needle):
    _one_line_error(capsys, main(command(inputs)), needle)


# ----------------------------------------------------------------- sweeps and specs
@pytest.mark.parametrize(("text", "needle"), [("{}", "not a complete result record"),
                                              ("{\"cell_id\": ", "not valid JSON"), ("[]", "expected a JSON object"),
                                              ("[" * 100_000 + "]" * 100_000, "not valid JSON (nested too deeply)"),
                                              ('{"cell_id": ' + "1" * 5000 + "}", "not valid JSON (Exceeds the limit")])
def test_report_on_a_damaged_result_record_is_one_line_naming_it(inputs, tmp_path, capsys, text, needle):
    shutil.copytree(inputs["sweep"], tmp_path / "sweep")
    bad = tmp_path / "sweep" / "results" / "bad.json"
    bad.write_text(text)
    _one_line_error(capsys, main(["report", str(tmp_path / "sweep"), "--no-plots"]), str(bad), needle)


@pytest.mark.parametrize(("change", "needle"), [
    (lambda r: r["result"].update(eval={"score": [1]}), "its result's eval.score is a JSON array, not a number"),
    (lambda r: r["result"].update(reward=0.5), "its result's reward is 0.5, not an object"),
    (lambda r: r["result"]["reward"].update(gt_accuracy="high"), "reward.gt_accuracy is 'high', not a number"),
    (lambda r: r["result"]["reward"].update(routing=[1]), "reward.routing is a JSON array, not an object"),
    (lambda r: r["result"].update(relabel=3), "its result's relabel is 3, not an object"),
    (lambda r: r["config"].update(preset=5), "its config's preset is 5, not a string"),
    (lambda r: r["config"].update(seed="one"), "its config's seed is 'one', not an integer"),
    (lambda r: r["config"].update(annotators={"n": 3}), "annotators is a JSON object, not an integer or null"),
    (lambda r: r["config"].pop("seed"), "its config names no seed"),
    (lambda r: r.update(cell_id=["x"]), "its cell_id and status are not strings"),
    (lambda r: r["result"]["eval"].update(score=10**400), "its result's eval.score is 1000000"),
    (lambda r: r["result"]["reward"].update(return_spearman=-(10**400)), "reward.return_spearman is -1000000"),
    (lambda r: r["result"]["reward"]["routing"].update(ami_type=[[]]), "reward.routing.ami_type is a JSON array, not a "
                                                                     "number"),
    (lambda r: r["result"]["reward"]["routing"].update(utilization=[0.5, None]),
     "reward.routing.utilization is a JSON array, not a list of numbers"),
    (lambda r: r["result"]["reward"]["routing"].update(utilization=1e300),
     "reward.routing.utilization is 1e+300, not a list of numbers"),
    (lambda r: r["result"]["reward"]["routing"].update(experts=None), "reward.routing.experts is None, not an integer"),
    (lambda r: r["result"]["reward"]["routing"].update(expert_correlation=0.9, ami_type_null=3),
     "reward.routing.ami_type_null is 3, not an object"),  # crashed the router section (AttributeError)
    (lambda r: r["result"]["reward"]["routing"].update(gradient_norms={"router_to_experts": "x"}),
     "reward.routing.gradient_norms.router_to_experts is 'x', not a number"),
    (lambda r: r["result"]["reward"]["routing"].update(load_by_type={"0": [0.5, "a"]}),
     "reward.routing.load_by_type.0 is a JSON array, not a list of numbers"),
    (lambda r: r["result"]["reward"]["routing"].update(load_by_type=[[0.5]]),
     "reward.routing.load_by_type is a JSON array, not an object of lists of numbers"),
    (lambda r: r["result"]["reward"].update(annotators={"annotators": [{"type": None}], "rewards": {}}),
     "reward.annotators.annotators[0].type is None, not an integer"),
    (lambda r: r["result"]["reward"].update(annotators={"annotators": {"0": {"type": 1}}, "rewards": {}}),
     "reward.annotators.annotators is a JSON object, not a list of objects"),
    (lambda r: r["result"]["reward"].update(annotators={"rewards": {"expert-x": {"gt_accuracy": 0.5}}}),
     "reward.annotators.rewards has the key 'expert-x', not expert-<index>"),
    (lambda r: r["result"]["reward"].update(annotators={"rewards": None}),
     "reward.annotators.rewards is None, not an object of objects"),
    (lambda r: r["result"]["reward"].update(annotators={"rewards": {"population": []}}),
     "reward.annotators.rewards.population is a JSON array, not an object"),
    (lambda r: r["result"]["reward"].update(annotators={"rewards": {}, "population": [0.5, True]}),
     "reward.annotators.population is a JSON array, not a list of numbers"),
    (lambda r: r["result"]["reward"].update(annotators={"rewards": {}, "type_groups": [0, 0.5]}),
     "reward.annotators.type_groups is a JSON array, not a list of integers"),
    (lambda r: r["result"]["eval"].update(episodes=1.5), "its result's eval.episodes is 1.5, not an integer"),
    (lambda r: r["result"]["eval"].update(ci95=[1.0]), "eval.ci95 is a JSON array, not a list of 2 numbers"),
    (lambda r: r["result"]["eval"].update(evaluations=[{"step": 10}]), "its result's eval.evaluations[0] has no score"),
    (lambda r: r["result"].update(dataset={"success_rate": "high"}), "dataset.success_rate is 'high', not a number"),
    (lambda r: r["config"].update(x=[1, 2]), "its config's x is a JSON array, not a single value"),  # a column
])
def test_report_on_a_record_with_a_value_of_the_wrong_kind_is_one_line_naming_it(inputs, tmp_path, capsys, change,
                                                                                  needle):
    shutil.copytree(inputs["sweep"], tmp_path / "sweep")
    path = sorted((tmp_path / "sweep" / "results").glob("*prefmoe*.json"))[0]
    record = json.loads(path.read_text())
    change(record)
    path.write_text(json.dumps(record))
    _one_line_error(capsys, main(["report", str(tmp_path / "sweep"), "--no-plots"]), str(path), needle)


def test_report_on_a_missing_cell_record_whose_reason_is_no_text_is_one_line_naming_it(inputs, tmp_path, capsys):
    shutil.copytree(inputs["sweep"], tmp_path / "sweep")
    path = tmp_path / "sweep" / "missing" / "antmaze.json"
    record = json.loads(path.read_text())
    record["reason"] = ["no AntMaze builder"]
    path.write_text(json.dumps(record))
    _one_line_error(capsys, main(["report", str(tmp_path / "sweep"), "--no-plots"]), str(path),
                    "its reason is a JSON array, not a string")


def test_report_on_a_sweep_with_a_garbled_spec_json_is_one_line_naming_it(inputs, tmp_path, capsys):
    shutil.copytree(inputs["sweep"], tmp_path / "sweep")
    (tmp_path / "sweep" / "spec.json").write_text("{\"name\": \"tab")
    code = main(["report", str(tmp_path / "sweep"), "--no-plots"])
    _one_line_error(capsys, code, str(tmp_path / "sweep" / "spec.json"), "not valid JSON")


@pytest.mark.parametrize(("spec", "needle"), [({"name": "x"}, "gives its cells no task and no model"),
                                              ({"grids": [{"task": "hopper-medium-replay"}]}, "no model"),
                                              ({"grids": [{"model": "mr", "tsk": "x"}]}, "unknown field(s) tsk")])
def test_an_incomplete_spec_is_one_line_listing_what_is_missing(tmp_path, capsys, spec, needle):
    (tmp_path / "s.json").write_text(json.dumps(spec))
    code = main(["bench", "spec", str(tmp_path / "s.json"), "--out", str(tmp_path / "sw")])
    _one_line_error(capsys, code, str(tmp_path / "s.json"), needle)
    assert not (tmp_path / "sw").exists()


@pytest.mark.parametrize(("spec", "sets", "needle"), [
    ({"grids": [{"task": 7, "model": "mr"}]}, [], "invalid task = 7 (task must be a string)"),
    ({"grids": [{"task": "hopper-medium-replay", "model": "mr"}], "vary": ["pairs"]}, [], "`vary` ['pairs']"),
    ({"grids": [{"task": "hopper-medium-replay", "model": "mr"}]}, ["--set", "task=7"], "--set task: "),
    ({"grids": [{"task": "hopper-medium-replay", "model": "mr"}]}, ["--set", "flip_rate=Infinity"],
     "flip_rate must be a finite number"),
    ({"grids": [{"task": "hopper-medium-replay", "model": "mr"}]}, ["--set", "pairs=" + "1" * 5000],
     "(pairs must be an integer)"),  # past Python's 4300-digit limit: json raises ValueError, read as text
    ({"grids": [{"task": "hopper-medium-replay", "model": "mr"}]}, ["--set", "pairs=" + "[" * 5000 + "]" * 5000],
     "(pairs must be an integer)"),  # nested past the recursion limit: RecursionError, read as text
])
def test_a_spec_or_set_value_of_the_wrong_type_is_one_line(tmp_path, capsys, spec, sets, needle):
    (tmp_path / "s.json").write_text(json.dumps(spec))
    code = main(["bench", "spec", str(tmp_path / "s.json"), "--list", "--out", str(tmp_path / "sw"), *sets])
    _one_line_error(capsys, code, needle)


@pytest.mark.parametrize("kind", ["config", "spec"])
@pytest.mark.parametrize("content", [b"\xff\xfe\x00{}", None])  # not UTF-8; a folder
def test_a_config_or_spec_file_that_is_not_text_is_one_line_naming_it(tmp_path, capsys, kind, content):
    path = tmp_path / f"{kind}.json"
    path.write_bytes(content) if content is not None else path.mkdir()
    argv = (["run", "--config", str(path), "--preset", "smoke", "--out", str(tmp_path / "out")] if kind == "config"
            else ["bench", "spec", str(path), "--list", "--out", str(tmp_path / "sw")])
    needle = "not UTF-8 text" if content is not None else "is a folder" if kind == "config" else "nor a spec file"
    _one_line_error(capsys, main(argv), str(path), needle)


# ----------------------------------------------------------------- refused writes: read-only and full file systems
def _writing_commands(i: dict[str, Path], out: Path) -> dict[str, list[str]]:
    return {
        "labels flip": ["labels", "flip", str(i["pool"]), "--rate", "0.1", "--out", str(out / "f.pool")],
        "labels export-csv": ["labels", "export-csv", str(i["pool"]), "--out", str(out / "f.csv")],
        "labels import-csv": ["labels", "import-csv", str(i["csv"]), "--dataset", str(i["toy"]), "--out",
                              str(out / "c.pool")],
        "labels import-unirlhf": ["labels", "import-unirlhf", str(i["uni"]), "--dataset", str(i["toy"]), "--out",
                                  str(out / "u.pool")],
        "labels simulate": ["labels", "simulate", "--dataset", str(i["hopper"]), "--pairs", "20", "--segment-len",
                            "8", "--annotators", "3", "--out", str(out / "s.pool")],
        "reward train": ["reward", "train", "--dataset", str(i["toy"]), "--labels", str(i["pool"]), "--out",
                         str(out / "rt"), "--model", "mr", "--preset", "smoke", "--epochs", "1", "--device", "cpu",
                         "--quiet"],
        **{k: v for k, v in _reward_commands(i, i["reward"], out).items() if k != "reward eval"},
        "policy train": ["policy", "train", "--dataset", str(i["hopper"]), "--out", str(out / "pt"), "--preset",
                         "smoke", "--steps", "5", "--final-episodes", "1", "--quiet"],
        "run": ["run", "hopper-medium-replay", "--dataset", str(i["hopper"]), "--preset", "smoke", "--pairs", "40",
                "--annotators", "4", "--reward-epochs", "1", "--policy-steps", "5", "--threads", "1", "--device",
                "cpu", "--out", str(out / "run"), "--quiet"],
        "report": ["report", str(i["sweep"]), "--out", str(out / "report"), "--no-plots"],
        "bench spec": ["bench", "spec", str(i["spec"]), "--preset", "smoke", "--out", str(out / "sw"), "--quiet"],
    }


WRITING = sorted(_writing_commands({k: Path(k) for k in ("pool", "csv", "toy", "uni", "reward", "hopper", "sweep",
                                                        "spec")}, Path("out")))


@needs_read_only
@pytest.mark.parametrize("command", WRITING)
def test_a_command_writing_into_a_read_only_folder_is_one_line_naming_what_it_could_not_write(inputs, tmp_path,
                                                                                              capsys, command):
    with read_only_folder(tmp_path / "ro") as ro:
        code = main(_writing_commands(inputs, ro)[command])
        err = _one_line_error(capsys, code, str(ro))
        assert "Read-only file system" in err or "Permission denied" in err, err
        assert list(ro.iterdir()) == []


@needs_mount
@pytest.mark.parametrize("command", WRITING)
def test_a_command_writing_onto_a_full_disk_is_one_line_and_leaves_no_temporary_file(inputs, tmp_path, capsys,
                                                                                     command):
    with small_filesystem(tmp_path / "full", "64k") as full:
        filler = full / "filler"
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
        with pytest.raises(OSError, match="No space left"):  # fill the disk to the last byte
            try:
                while True:
                    os.write(fd, b"\0" * 4096)
            finally:
                os.close(fd)
        code = main(_writing_commands(inputs, full)[command])
        _one_line_error(capsys, code, "No space left on device", str(full))
        assert leftovers(full) == []
        written = [p for p in full.rglob("*") if p.is_file() and p != filler and p.stat().st_size > 0]
        assert written == [], written


@needs_mount
def test_relabel_into_a_disk_that_fills_up_midway_is_one_line_and_keeps_no_partial_file(inputs, tmp_path, capsys):
    with small_filesystem(tmp_path / "full", "16k") as full:
        code = main(_reward_commands(inputs, inputs["reward"], full)["relabel"])
        _one_line_error(capsys, code, str(full / "r.hdf5"), "No space left on device")
        assert list(full.iterdir()) == []
