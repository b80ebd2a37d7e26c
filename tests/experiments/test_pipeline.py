"""The pipeline as one command: every stage runs, its outputs stay in the run folder and a rerun reuses them."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from prefmoe.cli.main import main
from prefmoe.data.locate import DataLocator, cache_path, load_dataset
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.experiments import pipeline as pipeline_module
from prefmoe.experiments.pipeline import PipelineConfig, run_pipeline
from tests.experiments.pipeline_fixtures import local_locator


def _config(dataset: Path, **changes: object) -> PipelineConfig:
    values = dict(preset="smoke", dataset=str(dataset), pairs=60, annotators=4, reward_epochs=1, policy_steps=20,
                  threads=1, device="cpu")
    values.update(changes)
    return PipelineConfig(**values)


def test_pipeline_runs_every_stage_and_writes_a_result_with_eval_reward_metrics_and_config(button_press, tmp_path):
    result = run_pipeline(_config(button_press), tmp_path / "run", local_locator(tmp_path), log=lambda _m: None,
                          progress=False)
    on_disk = json.loads((tmp_path / "run" / "result.json").read_text())
    assert on_disk["eval"]["metric"] == "success_rate"
    assert 0.0 <= on_disk["eval"]["score"] <= 100.0
    assert on_disk["reward"]["val_accuracy"] is not None
    assert on_disk["config"]["model"] == "prefmoe" and on_disk["config"]["threads"] == 1
    from prefmoe.data.locate import load_dataset

    assert on_disk["dataset"]["fingerprint"] == load_dataset(button_press).fingerprint()  # the content, not the path
    assert set(result["stages"]) == {"pool", "reward", "relabel", "policy"}
    for name in ("pool.safetensors", "reward/config.json", "relabeled.hdf5", "policy/result.json"):
        assert (tmp_path / "run" / name).exists(), name


def test_rerunning_a_finished_run_reuses_every_stage_and_gives_the_same_result(button_press, tmp_path):
    messages: list[str] = []
    first = run_pipeline(_config(button_press), tmp_path / "run", local_locator(tmp_path), log=lambda _m: None,
                         progress=False)
    second = run_pipeline(_config(button_press), tmp_path / "run", local_locator(tmp_path), log=messages.append,
                          progress=False)
    assert [m for m in messages if "running" in m] == []
    assert second["eval"] == first["eval"] and second["reward"] == first["reward"]


def test_a_dataset_replaced_in_place_retrains_the_reward_model_instead_of_reusing_it(button_press, tmp_path):
    import shutil

    from prefmoe.data.hdf5 import save_hdf5
    from prefmoe.data.locate import load_dataset

    data = tmp_path / "bp.hdf5"
    shutil.copy(button_press, data)
    config = _config(data, model="mr", stage="reward")
    first = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=lambda _m: None, progress=False)
    assert set(first["stages"]) == {"pool", "reward"} and first["stages"]["reward"]["seconds"] > 0  # for --list
    old = load_dataset(data)
    save_hdf5(old.with_rewards(-old.rewards), data)  # same path, same config: only the content says it changed
    messages: list[str] = []
    again = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=messages.append, progress=False)
    assert any(m.startswith("[reward] not reused") and "dataset_fingerprint" in m for m in messages)
    assert (tmp_path / "run" / "reward.stale" / "config.json").exists()  # the old model is kept, not deleted
    # made from other inputs, not damaged: its marker is set aside as stale, never called corrupt
    assert (tmp_path / "run" / "reward_metrics.json.stale").exists()
    assert (tmp_path / "run" / "pool.safetensors.stale").exists()  # the pool of the old dataset, kept
    assert not list((tmp_path / "run").glob("*.corrupt*"))
    trained = json.loads((tmp_path / "run" / "reward" / "config.json").read_text())
    assert trained["dataset_fingerprint"] == load_dataset(data).fingerprint() != old.fingerprint()
    assert again["reward"] == json.loads((tmp_path / "run" / "reward_metrics.json").read_text())  # the new model's


def test_seeds_vary_the_reward_model_but_not_the_pool(button_press, tmp_path):
    run_pipeline(_config(button_press, seed=0, stage="reward"), tmp_path / "a", local_locator(tmp_path),
                 log=lambda _m: None, progress=False)
    run_pipeline(_config(button_press, seed=1, stage="reward"), tmp_path / "b", local_locator(tmp_path),
                 log=lambda _m: None, progress=False)
    assert (tmp_path / "a" / "pool.safetensors").read_bytes() == (tmp_path / "b" / "pool.safetensors").read_bytes()
    assert not (tmp_path / "a" / "relabeled.hdf5").exists()


def test_oracle_zero_and_bc_skip_the_reward_stages(button_press, tmp_path):
    for model in ("oracle", "zero", "bc"):
        result = run_pipeline(_config(button_press, model=model), tmp_path / model, local_locator(tmp_path),
                              log=lambda _m: None, progress=False)
        assert set(result["stages"]) == {"policy"}
        assert result["eval"]["algo"] == ("bc" if model == "bc" else "iql")
        trained = json.loads((tmp_path / model / "policy" / "config.json").read_text())["config"]
        assert result["policy_config"] == trained  # the record says what the policy trained with
        assert trained["steps"] == 20 and trained["algo"] == result["eval"]["algo"]
    policy = json.loads((tmp_path / "zero" / "policy" / "config.json").read_text())
    assert policy["reward_scaling"]["scale"] == 1.0  # IQL saw the constant reward, not the task's
    oracle = json.loads((tmp_path / "oracle" / "policy" / "config.json").read_text())
    assert oracle["reward_scaling"]["scale"] != 1.0


def test_a_run_folder_with_other_settings_is_refused(button_press, tmp_path):
    run_pipeline(_config(button_press, stage="reward"), tmp_path / "run", local_locator(tmp_path), log=lambda _m: None,
                 progress=False)
    with pytest.raises(PrefMoEError, match="other settings"):
        run_pipeline(_config(button_press, stage="reward", pairs=50), tmp_path / "run", local_locator(tmp_path),
                     log=lambda _m: None, progress=False)


def test_cli_run_with_an_unknown_model_exits_2_with_one_line(capsys):
    assert main(["run", "button-press", "--model", "nope", "--out", "unused"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown model 'nope'" in err[0]


def test_every_run_flag_has_its_own_help_from_the_field_docstring():
    import dataclasses

    helps = {f.name: PipelineConfig.field_doc(f.name) for f in dataclasses.fields(PipelineConfig) if f.name != "task"}
    assert all(helps.values()), [name for name, text in helps.items() if not text]
    assert len(set(helps.values())) == len(helps)
    assert "cuda" in helps["device"] and "threads" in helps["threads"]


def test_the_run_summary_says_where_the_policy_lies_against_the_behaviour_data():
    from prefmoe.cli.run import format_summary

    def summary(lo: float, hi: float) -> str:
        result = {"config": {"task": "button-press", "model": "mr", "preset": "cpu", "seed": 0},
                  "dataset": {"n_transitions": 10, "n_episodes": 1, "success_rate": 0.43},
                  "eval": {"metric": "success_rate", "score": (lo + hi) / 2, "ci95": [lo, hi], "episodes": 50}}
        return format_summary(result, "out")

    assert "its 95% CI lies below the behaviour data's 43.0" in summary(5.6, 23.8)
    assert "its 95% CI lies above the behaviour data's 43.0" in summary(54.2, 79.2)
    assert "its 95% CI includes the behaviour data's 43.0" in summary(30.0, 50.0)
    assert "behaviour success rate 43.0%" in summary(30.0, 50.0)
    zero = {"config": {"task": "hopper-medium-replay", "model": "mr", "preset": "cpu", "seed": 0},
            "dataset": {"n_transitions": 10, "n_episodes": 1, "normalized_score_mean": 0.0},
            "eval": {"metric": "normalized_score", "score": 5.0, "ci95": [2.0, 8.0], "episodes": 10}}
    text = format_summary(zero, "out")  # a behaviour score of 0 is a score, not a missing one
    assert "; behaviour normalized score 0.0\n" in text and "its 95% CI lies above the behaviour data's 0.0" in text


def test_the_run_summary_of_an_annotator_aware_model_shows_its_memberships():
    from prefmoe.cli.run import format_summary

    result = {"config": {"task": "hopper-medium-replay", "model": "prefmoe-annotator", "preset": "cpu", "seed": 0},
              "dataset": {"n_transitions": 10, "n_episodes": 1, "normalized_score_mean": 13.0},
              "reward": {"val_accuracy": 0.83, "bayes_ceiling": 0.94, "gt_accuracy": 0.95, "return_spearman": 0.97,
                         "routing": None, "annotators": {"ami_type": 0.374, "confident_share": 0.1,
                                                         "expert_annotators": [3, 1, 5, 1],
                                                         "population_accuracy": 0.638}}}
    text = format_summary(result, "out")
    assert "AMI(argmax membership, annotator type) 0.374" in text and "population mixture 63.8%" in text


def test_a_cell_that_names_no_readout_takes_its_models_default_and_is_the_cell_that_names_it(monkeypatch):
    from prefmoe.experiments.spec import cell_id, make_cell
    from prefmoe.models.prefmmt import PrefMMT
    from prefmoe.models.pt import PreferenceTransformer

    monkeypatch.setattr(PrefMMT, "default_readout", "last")  # the default before the readout sweep chose one
    base = PipelineConfig(task="button-press", model="prefmmt", seed=0)
    last_id = cell_id(base)
    assert base.readout is None and base.relabel_readout == "last" and "readout" not in base.to_dict()
    assert last_id == cell_id(base.replace(readout="last"))  # what every cell left at `last` was before
    monkeypatch.setattr(PrefMMT, "default_readout", "window")  # the data chose another readout for PrefMMT
    assert base.relabel_readout == "window" and base.to_dict()["readout"] == "window"
    assert cell_id(base) == cell_id(base.replace(readout="window")) != last_id  # the readout sweep's window cell
    assert cell_id(base.replace(readout="last")) == last_id  # an explicit `last` keeps the earlier id
    assert base.replace(model="pt").relabel_readout == PreferenceTransformer.default_readout  # not PrefMMT's
    assert base.replace(model="mr").relabel_readout == "last" and "readout" not in base.replace(model="mr").to_dict()
    spec_cell = make_cell({"task": "button-press", "model": "prefmmt", "seed": 0})
    assert spec_cell.cell_id == cell_id(base.replace(readout="window"))
    monkeypatch.setattr(PreferenceTransformer, "default_readout", "window")
    assert base.replace(model="pt").relabel_readout == "window"
    with pytest.raises(PrefMoEError, match="relabel_stride"):  # a stride needs `last`, the default included
        PipelineConfig(task="button-press", model="prefmmt", relabel_stride=10)


def test_a_cell_that_stops_at_the_reward_model_keeps_its_id_when_the_models_default_readout_changes(monkeypatch):
    from prefmoe.experiments.spec import cell_id, load_spec, resolve_cells
    from prefmoe.models.prefmmt import PrefMMT

    reward = PipelineConfig(task="hopper-medium-replay", model="prefmmt", seed=0, stage="reward")
    ids = {c.cell_id for c in resolve_cells(load_spec("annotator"), {"threads": 1}) if c.config.stage == "reward"}
    before = cell_id(reward)
    assert "readout" not in reward.replace(readout="window", relabel_reward=None).to_dict()
    monkeypatch.setattr(PrefMMT, "default_readout", "window")
    assert cell_id(reward) == before == cell_id(reward.replace(readout="tiled"))  # it relabels nothing
    assert cell_id(reward.replace(stage="all")) != cell_id(reward.replace(stage="all", readout="last"))
    assert ids == {c.cell_id for c in resolve_cells(load_spec("annotator"), {"threads": 1})
                   if c.config.stage == "reward"}  # the annotator sweep's finished reward cells stay its cells


def test_every_committed_sweep_record_is_the_cell_its_id_names():
    """The sweeps' committed records (docs/results/*/results) are found again by a fresh clone only while their
    configs still hash to their ids: a change to `to_dict` that moves an id would rerun finished cells. A stored
    config that leaves a later field out held its earlier value (`readout` absent: `last`, whatever a model's
    default is now)."""
    from prefmoe.experiments.spec import cell_id
    from prefmoe.experiments.sweep_data import with_later_fields

    records = sorted((Path(__file__).parents[2] / "docs" / "results").glob("*/results/*.json"))
    assert len(records) >= 100
    for path in records:
        record = json.loads(path.read_text())
        config = PipelineConfig.from_dict(with_later_fields(record["config"], PipelineConfig.later_fields))
        assert cell_id(config) == record["cell_id"] == path.stem, path
        assert config.to_dict() == record["config"], path  # what a resumed cell compares with its config.json


def test_a_reward_stage_config_keeps_how_it_was_set_to_relabel_when_replaced():
    reward = PipelineConfig(task="button-press", model="prefmoe-annotator", stage="reward", readout="window",
                            relabel_reward="majority")
    assert not {"readout", "relabel_reward"} & set(reward.to_dict())
    full = reward.replace(stage="all")
    assert (full.readout, full.relabel_reward) == ("window", "majority")
    assert set(PipelineConfig.relabel_fields) <= set(PipelineConfig.later_fields) & set(
        PipelineConfig.post_reward_fields)  # only fields earlier ids never held, and none the reward model uses


def test_a_cell_folder_without_a_readout_was_read_with_last_whatever_the_models_default_is_now(monkeypatch,
                                                                                              tmp_path):
    from prefmoe.experiments.pipeline import CellFolder
    from prefmoe.models.prefmmt import PrefMMT
    from prefmoe.run_folder import setting_changes

    monkeypatch.setattr(PrefMMT, "default_readout", "last")
    stored = PipelineConfig(task="button-press", model="prefmmt").to_dict()  # written while the default was last
    monkeypatch.setattr(PrefMMT, "default_readout", "window")
    now = PipelineConfig(task="button-press", model="prefmmt").to_dict()
    assert setting_changes(stored, now, CellFolder(tmp_path).defaults()) == ['readout "last" -> "window"']
    assert setting_changes(stored, {**now, "readout": "last"}, CellFolder(tmp_path).defaults()) == []


def test_a_later_field_at_its_default_leaves_cell_ids_of_earlier_runs_unchanged():
    from prefmoe.experiments.spec import cell_id

    earlier = {"annotators": None, "assignment": "random", "balance_coef": None, "crowd": "mixed", "dataset": None,
               "device": "cpu", "experts": None, "flip_rate": 0.0, "labels": None, "model": "oracle", "pairs": 2000,
               "policy_steps": None, "pool_seed": 0, "preset": "cpu", "reward_epochs": None, "seed": 0,
               "segment_len": None, "stage": "all", "subsample": None, "task": "button-press", "threads": 1}
    config = PipelineConfig.from_dict(earlier)  # written by 0.1.0 before relabel_stride existed
    assert config.relabel_stride == 1 and config.relabel_readout == "last" and config.to_dict() == earlier
    assert cell_id(config) == "button-press--oracle--s0--72d0406a4b"  # the id 0.1.0 gave this cell
    strided = config.replace(relabel_stride=20)
    assert strided.to_dict()["relabel_stride"] == 20 and cell_id(strided) != cell_id(config)
    with pytest.raises(PrefMoEError, match="relabel_stride"):
        PipelineConfig(relabel_stride=0).validate()
    windowed = config.replace(readout="window")
    assert windowed.to_dict()["readout"] == "window" and cell_id(windowed) != cell_id(config)
    with pytest.raises(PrefMoEError, match="unknown readout"):
        PipelineConfig(readout="middle").validate()
    with pytest.raises(PrefMoEError, match="`last` readout only"):
        PipelineConfig(readout="tiled", relabel_stride=5).validate()


def test_the_pipeline_relabels_with_the_configured_stride(button_press, tmp_path):
    result = run_pipeline(_config(button_press, model="pt", readout="last", relabel_stride=20), tmp_path / "run",
                          local_locator(tmp_path), log=lambda _m: None, progress=False)
    meta = load_dataset(tmp_path / "run" / "relabeled.hdf5").metadata["relabel"]
    assert meta["stride"] == 20 and meta["exact"] is False and result["config"]["relabel_stride"] == 20


def test_the_pipeline_relabels_with_the_configured_readout(button_press, tmp_path):
    result = run_pipeline(_config(button_press, model="pt", readout="window"), tmp_path / "run",
                          local_locator(tmp_path), log=lambda _m: None, progress=False)
    meta = load_dataset(tmp_path / "run" / "relabeled.hdf5").metadata["relabel"]
    assert meta["readout"] == "window" and result["config"]["readout"] == "window"
    assert set(result["relabel"]) == {"spearman_step", "spearman_return", "spearman_segment"}


def test_cells_differing_only_in_post_reward_fields_share_one_reward_model(button_press, tmp_path):
    from prefmoe.experiments.spec import reward_id

    last, window = _config(button_press, model="pt", readout="last"), _config(button_press, model="pt",
                                                                              readout="window")
    assert reward_id(last) == reward_id(window)
    assert reward_id(last) != reward_id(last.replace(seed=1))
    shared, logs = tmp_path / "rewards" / reward_id(last), []
    first = run_pipeline(last, tmp_path / "a", local_locator(tmp_path), log=lambda _m: None, progress=False,
                         reward_root=shared)
    second = run_pipeline(window, tmp_path / "b", local_locator(tmp_path), log=logs.append, progress=False,
                          reward_root=shared)
    assert "[reward] reused reward_metrics.json" in logs  # trained once, by the first cell
    assert first["reward"] == second["reward"]
    assert not (tmp_path / "b" / "reward").exists() and (shared / "reward").is_dir()
    assert json.loads((shared / "config.json").read_text())["model"] == "pt"
    readouts = [load_dataset(tmp_path / c / "relabeled.hdf5").metadata["relabel"]["readout"] for c in "ab"]
    assert readouts == ["last", "window"]
    with pytest.raises(PrefMoEError, match="other settings"):
        run_pipeline(last.replace(pairs=61), tmp_path / "c", local_locator(tmp_path), log=lambda _m: None,
                     progress=False, reward_root=shared)


def test_a_shared_reward_folder_without_its_checkpoints_trains_again_and_sets_nothing_aside(button_press, tmp_path):
    from prefmoe.experiments.spec import reward_id

    last, window = _config(button_press, model="pt"), _config(button_press, model="pt", readout="window")
    shared, logs = tmp_path / "rewards" / reward_id(last), []
    first = run_pipeline(last, tmp_path / "a", local_locator(tmp_path), log=lambda _m: None, progress=False,
                         reward_root=shared)
    shutil.rmtree(shared / "reward" / "checkpoints")  # what a clone of a committed results folder holds
    second = run_pipeline(window, tmp_path / "b", local_locator(tmp_path), log=logs.append, progress=False,
                          reward_root=shared)
    assert any(line.startswith("[reward] not reused:") and "no checkpoint" in line for line in logs)
    assert first["reward"] == second["reward"]  # the same seed trains the same model again
    assert not list(shared.rglob("*.corrupt")) and (shared / "reward" / "checkpoints").is_dir()


def test_the_relabel_reward_of_an_annotator_model_is_a_post_reward_choice(button_press, tmp_path):
    from prefmoe.experiments.spec import cell_id, reward_id

    default = _config(button_press, model="prefmoe-annotator")
    majority = default.replace(relabel_reward="majority")
    assert cell_id(default.replace(relabel_reward="population")) == cell_id(default)  # the default, named
    assert cell_id(majority) != cell_id(default) and reward_id(majority) == reward_id(default)
    shared, logs = tmp_path / "rewards" / reward_id(default), []
    for name, config in (("a", default), ("b", majority)):
        run_pipeline(config, tmp_path / name, local_locator(tmp_path), log=logs.append, progress=False,
                     reward_root=shared)
    assert "[reward] reused reward_metrics.json" in logs  # one reward model for both
    meta = [load_dataset(tmp_path / c / "relabeled.hdf5").metadata["relabel"] for c in "ab"]
    assert [m["reward"] for m in meta] == ["population", "majority"]
    pi = json.loads((shared / "reward_metrics.json").read_text())["annotators"]["population"]
    assert meta[0]["reward_weights"] == pytest.approx(pi, abs=1e-5)
    assert meta[1]["reward_weights"] == [1.0 if k == int(np.argmax(pi)) else 0.0 for k in range(len(pi))]
    with pytest.raises(PrefMoEError, match="relabel_reward must be unset or a reward pt holds"):
        _config(button_press, model="pt", relabel_reward="majority")
    with pytest.raises(PrefMoEError, match="choose from population, majority or expert-k, k < 2"):
        _config(button_press, model="prefmoe-annotator", relabel_reward="expert-2", experts=2)


def test_the_record_says_what_the_reward_model_trained_with_and_matches_the_presets(button_press, tmp_path):
    config = _config(button_press, model="pt", stage="reward")
    result = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=lambda _m: None, progress=False)
    trained = json.loads((tmp_path / "run" / "reward" / "config.json").read_text())
    assert result["reward_settings"]["train_config"] == trained["train_config"]  # epochs=1 from the cell, etc.
    assert result["reward_settings"]["train_config"]["epochs"] == 1
    assert result["reward_settings"] == pipeline_module.reward_settings(config)  # what the sweep compares
    assert "max_timestep" not in result["reward_settings"]["model_config"]  # the pool's, not a preset's
    assert pipeline_module.reward_settings(config.replace(model="oracle")) is None


def test_a_cells_policy_takes_its_tasks_settings_at_the_preset(monkeypatch):
    from prefmoe.rl import config as rl_config

    monkeypatch.setitem(rl_config.TASK_SETTINGS, "cpu", {"hopper-medium-replay": {"steps": 300_000}})
    cell = PipelineConfig(task="hopper-medium-replay", model="oracle", preset="cpu")
    assert pipeline_module.policy_config(cell, get_task(cell.task)).steps == 300_000
    assert pipeline_module.policy_config(cell.replace(model="bc"), get_task(cell.task)).steps == 300_000
    assert pipeline_module.policy_config(cell.replace(policy_steps=7), get_task(cell.task)).steps == 7
    other = cell.replace(task="hopper-medium-expert")
    assert pipeline_module.policy_config(other, get_task(other.task)).steps == 100_000


def test_a_relabeled_dataset_made_by_another_reward_model_is_not_reused(button_press, tmp_path):
    from prefmoe.data.hdf5 import save_hdf5

    config, logs = _config(button_press, model="pt"), []
    first = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=lambda _m: None, progress=False)
    relabeled = tmp_path / "run" / "relabeled.hdf5"
    data = load_dataset(relabeled)
    data.metadata["relabel"]["config_hash"] = "0ther0model00000"  # as if an earlier reward model had made it
    save_hdf5(data, relabeled)
    (tmp_path / "run" / "policy" / "result.json").unlink()
    second = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=logs.append, progress=False)
    assert any("[relabel] not reused" in m and "0ther0model00000" in m for m in logs)
    assert load_dataset(relabeled).metadata["relabel"]["config_hash"] != "0ther0model00000"
    assert second["relabel"] == first["relabel"]


def test_a_relabeled_dataset_from_another_checkpoint_of_the_same_run_is_not_reused(button_press, tmp_path):
    # what one machine meets after the reward model trained again: the same config (hash), other weights
    from prefmoe.checkpoint import checkpoint_digest
    from prefmoe.data.hdf5 import save_hdf5

    config, logs = _config(button_press, model="pt"), []
    first = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=lambda _m: None, progress=False)
    relabeled = tmp_path / "run" / "relabeled.hdf5"
    data = load_dataset(relabeled)
    weights = checkpoint_digest(tmp_path / "run" / "reward" / "checkpoints" / "best")
    assert data.metadata["relabel"]["checkpoint_sha256"] == weights
    data.metadata["relabel"]["checkpoint_sha256"] = "0ther0weights000" + weights[16:]
    save_hdf5(data, relabeled)
    (tmp_path / "run" / "policy" / "result.json").unlink()
    second = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=logs.append, progress=False)
    assert any("[relabel] not reused" in m and "0ther0weights000" in m and "trained again" in m for m in logs), logs
    assert load_dataset(relabeled).metadata["relabel"]["checkpoint_sha256"] == weights
    assert second["relabel"] == first["relabel"]
    # set aside as made from other inputs, not as corrupt
    stale = load_dataset(tmp_path / "run" / "relabeled.hdf5.stale")
    assert stale.metadata["relabel"]["checkpoint_sha256"].startswith("0ther0weights000")
    assert not (tmp_path / "run" / "relabeled.hdf5.corrupt").exists()
    # one made before relabeled files named their checkpoint: relabeled again, set aside beside the first
    data = load_dataset(relabeled)
    del data.metadata["relabel"]["checkpoint_sha256"]
    save_hdf5(data, relabeled)
    (tmp_path / "run" / "policy" / "result.json").unlink()
    logs.clear()
    third = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=logs.append, progress=False)
    assert any("[relabel] not reused" in m and "made before relabeled files named the checkpoint" in m
               and "relabeled.hdf5.stale-2" in m for m in logs), logs
    assert load_dataset(relabeled).metadata["relabel"]["checkpoint_sha256"] == weights
    assert third["relabel"] == first["relabel"]


def test_a_policy_run_on_another_relabeled_dataset_is_set_aside_and_trains_from_the_start(button_press, tmp_path):
    # what a fresh machine meets: the reward model trained again to other weights, and the cell's interrupted
    # policy run holds the fingerprint of the data the earlier model relabeled
    config, logs = _config(button_press, model="pt"), []
    first = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=lambda _m: None, progress=False)
    policy = tmp_path / "run" / "policy"
    doc = json.loads((policy / "config.json").read_text())
    (policy / "config.json").write_text(json.dumps({**doc, "dataset_fingerprint": "0ther0data000000"}))
    (policy / "result.json").unlink()
    second = run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=logs.append, progress=False)
    assert any(m.startswith("[policy] ") and "0ther0data000000" in m and "set aside" in m for m in logs), logs
    stale = json.loads((tmp_path / "run" / "policy.stale" / "config.json").read_text())
    assert stale["dataset_fingerprint"] == "0ther0data000000"  # kept, not deleted
    # a second set-aside goes beside the first, and the log names where
    doc = json.loads((policy / "config.json").read_text())
    (policy / "config.json").write_text(json.dumps({**doc, "dataset_fingerprint": "an0ther0data0000"}))
    (policy / "result.json").unlink()
    logs.clear()
    run_pipeline(config, tmp_path / "run", local_locator(tmp_path), log=logs.append, progress=False)
    assert any(m.startswith("[policy] ") and "set aside as policy.stale-2," in m for m in logs), logs
    assert json.loads((tmp_path / "run" / "policy.stale-2" / "config.json").read_text())["dataset_fingerprint"] == (
        "an0ther0data0000")
    assert json.loads((policy / "config.json").read_text())["dataset_fingerprint"] == doc["dataset_fingerprint"]
    assert second["eval"]["score"] == first["eval"]["score"]  # the same seed trains the same policy again
    assert json.loads((tmp_path / "run" / "stages.json").read_text())["policy"].get("earlier_sessions_s") is None


# ----------------------------------------------------------------- reuse only what verifies
def test_a_stage_is_reused_when_its_output_loads(tmp_path):
    from prefmoe.experiments.pipeline import Stages

    log: list[str] = []
    stages = Stages(tmp_path, log.append)
    marker = tmp_path / "out.json"
    assert stages.run("s", marker, lambda: marker.write_text("1"), load=lambda: int(marker.read_text())) == 1
    calls: list[int] = []
    again = Stages(tmp_path, log.append)
    assert again.run("s", marker, lambda: calls.append(1), load=lambda: int(marker.read_text())) == 1
    assert calls == [] and log[-1] == "[s] reused out.json"


def test_a_resumed_stage_counts_the_seconds_of_its_earlier_sessions(tmp_path):
    from prefmoe.atomic import read_json
    from prefmoe.experiments.pipeline import Stages

    log: list[str] = []
    marker = tmp_path / "out.json"
    Stages(tmp_path, log.append).run("s", marker, lambda: marker.write_text("1"), load=lambda: 1,
                                     earlier=lambda: 1234.5)
    recorded = read_json(tmp_path / "stages.json")["s"]
    assert recorded["earlier_sessions_s"] == 1234.5 and 1234.5 <= recorded["seconds"] < 1300
    assert log[0] == "[s] running (resumed after 1234 s of earlier sessions)"
    Stages(tmp_path / "b", print).run("s", tmp_path / "b.json", lambda: None, load=lambda: 1, earlier=lambda: 0.0)
    assert "earlier_sessions_s" not in read_json(tmp_path / "b" / "stages.json")["s"]


def test_a_stage_whose_output_does_not_load_is_set_aside_and_run_again(tmp_path):
    from prefmoe.atomic import read_json
    from prefmoe.experiments.pipeline import Stages

    marker = tmp_path / "out.json"
    Stages(tmp_path, print).run("s", marker, lambda: marker.write_text('{"v": 1}'), load=lambda: read_json(marker))
    marker.write_text('{"v": ')  # truncated
    log: list[str] = []
    value = Stages(tmp_path, log.append).run("s", marker, lambda: marker.write_text('{"v": 2}'),
                                             load=lambda: read_json(marker))
    assert value == {"v": 2}
    assert (tmp_path / "out.json.corrupt").read_text() == '{"v": '
    assert any(m.startswith("[s] not reused: ") and "not valid JSON" in m for m in log)


def test_an_unreadable_stages_file_leaves_each_stage_to_its_outputs(tmp_path):
    from prefmoe.experiments.pipeline import Stages

    marker = tmp_path / "out.json"
    Stages(tmp_path, print).run("s", marker, lambda: marker.write_text("1"), load=lambda: int(marker.read_text()))
    (tmp_path / "stages.json").write_text("{garbage")
    log: list[str] = []
    calls: list[int] = []
    assert Stages(tmp_path, log.append).run("s", marker, lambda: calls.append(1),
                                            load=lambda: int(marker.read_text())) == 1
    assert calls == [] and "stages.json: not valid JSON" in log[0]


@pytest.fixture(scope="module")
def finished_run(button_press: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("finished") / "run"
    result = run_pipeline(_config(button_press), root, DataLocator(search_path=(), cache_dir=root.parent / "c"),
                          log=lambda _m: None, progress=False)
    return root, result


def _scores(eval_result: dict) -> dict:
    """An evaluation without the path of the data it ran on (the resumed copies live elsewhere)."""
    return {k: v for k, v in eval_result.items() if k != "dataset"}


def _resume(finished_run, button_press, tmp_path, damage) -> tuple[dict, list[str]]:
    import shutil

    root = tmp_path / "run"
    shutil.copytree(finished_run[0], root)
    damage(root)
    log: list[str] = []
    result = run_pipeline(_config(button_press), root, local_locator(tmp_path), log=log.append, progress=False)
    return result, log


@pytest.mark.parametrize(("stage", "path"), [("pool", "pool.safetensors"), ("relabel", "relabeled.hdf5"),
                                             ("policy", "policy/result.json")])
def test_a_truncated_stage_output_is_redone_and_gives_the_same_result(finished_run, button_press, tmp_path, stage,
                                                                      path):
    def truncate(root: Path) -> None:
        data = (root / path).read_bytes()
        (root / path).write_bytes(data[: len(data) // 2])

    result, log = _resume(finished_run, button_press, tmp_path, truncate)
    assert any(m.startswith(f"[{stage}] not reused: ") for m in log), log
    assert any(m.startswith(f"[{stage}] running") for m in log), log
    assert _scores(result["eval"]) == _scores(finished_run[1]["eval"]) and result["reward"] == finished_run[1]["reward"]


def test_a_corrupt_policy_checkpoint_means_the_policy_stage_is_redone(finished_run, button_press, tmp_path):
    def flip(root: Path) -> None:
        data = bytearray((root / "policy" / "policy.safetensors").read_bytes())
        data[-10] ^= 0x20
        (root / "policy" / "policy.safetensors").write_bytes(bytes(data))

    result, log = _resume(finished_run, button_press, tmp_path, flip)
    assert any(m.startswith("[policy] not reused: ") and "checksum" in m for m in log), log
    assert _scores(result["eval"]) == _scores(finished_run[1]["eval"])


@pytest.mark.parametrize("damage", ["flipped byte", "truncated", "random bytes"])
def test_a_corrupt_reward_checkpoint_is_a_clear_error_not_a_reused_stage(finished_run, button_press, tmp_path,
                                                                         capsys, damage):
    import shutil

    root = tmp_path / "run"
    shutil.copytree(finished_run[0], root)
    best = root / "reward" / "checkpoints" / "best.safetensors"
    data = bytearray(best.read_bytes())
    data[-10] ^= 0x20
    best.write_bytes({"flipped byte": bytes(data), "truncated": bytes(data[: len(data) // 2]),
                      "random bytes": os.urandom(4096)}[damage])
    cfg = _config(button_press)
    args = ["run", cfg.task, "--out", str(root), *[f"--{k.replace('_', '-')}={v}" for k, v in cfg.to_dict().items()
                                                   if k != "task" and v is not None], "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "best.safetensors: corrupt file" in err or "checkpoints/best: corrupt checkpoint" in err


@pytest.mark.parametrize("text", ["", "{\"task\": ", "[1, 2]", "\x00\xff"])
def test_a_garbage_config_json_on_resume_is_one_error_naming_it(finished_run, button_press, tmp_path, text):
    import shutil

    shutil.copytree(finished_run[0], tmp_path / "run")
    (tmp_path / "run" / "config.json").write_bytes(text.encode("latin1"))
    with pytest.raises(PrefMoEError, match=r"run/config.json: .*; it says which run the folder holds"):
        run_pipeline(_config(button_press), tmp_path / "run", local_locator(tmp_path), log=lambda _m: None,
                     progress=False)


def test_a_garbage_stages_json_on_resume_reuses_the_outputs_that_verify(finished_run, button_press, tmp_path):
    result, log = _resume(finished_run, button_press, tmp_path,
                          lambda root: (root / "stages.json").write_text("{\"pool\": {\"sec"))
    assert [m for m in log if m.endswith("running")] == []
    assert result["eval"] == finished_run[1]["eval"]


def test_the_pipelines_scalars_go_to_each_stages_tensorboard_and_to_wandb_by_stage(button_press, tmp_path):
    from prefmoe.training.scalar_log import WandbRun
    from tests.training.test_scalar_log import FakeWandbRun

    wandb = FakeWandbRun()
    run_pipeline(_config(button_press), tmp_path / "run", local_locator(tmp_path), log=lambda _m: None, progress=False,
                 tensorboard=True, wandb=WandbRun(wandb))
    for stage in ("reward", "policy"):
        assert list((tmp_path / "run" / stage / "tensorboard").glob("events.out.tfevents.*")), stage
    keys = {k for row in wandb.logged for k in row}
    assert {"reward/train/loss", "reward/step", "policy/eval/score", "policy/step"} <= keys


def test_resume_point_names_the_kept_stages_and_the_policys_checkpoint(button_press, tmp_path):
    from prefmoe.experiments.pipeline import resume_point
    from prefmoe.rl.config import preset_config
    from prefmoe.rl.policy_run import train_policy

    root = tmp_path / "run"
    run_pipeline(_config(button_press, stage="reward"), root, local_locator(tmp_path), log=lambda _m: None,
                 progress=False)
    assert resume_point(root) == "the finished stages (pool, reward) are kept"
    config = preset_config("smoke", steps=500, eval_episodes=0, device="cpu")
    train_policy(load_dataset(button_press), root / "policy", config, progress=False, stop_after=300)
    assert resume_point(root) == ("the finished stages (pool, reward) are kept; the policy resumes from step 250 of "
                                  f"500 (its latest checkpoint, {root / 'policy' / 'checkpoints' / 'latest'})")


def test_a_resumed_policy_stage_counts_the_time_of_the_session_that_was_cut(button_press, tmp_path, monkeypatch):
    from prefmoe.rl.policy_run import run_status, train_policy

    config, root = _config(button_press, policy_steps=500), tmp_path / "run"
    monkeypatch.setattr(pipeline_module, "train_policy", lambda *a, **k: train_policy(*a, **k, stop_after=300))
    with pytest.raises(PrefMoEError):  # the session ends after 300 updates, its checkpoint at 250
        run_pipeline(config, root, local_locator(tmp_path), log=lambda _m: None, progress=False)
    first_session = run_status(root / "policy")["wall_s"]
    assert run_status(root / "policy")["step"] == 250 and first_session > 0
    monkeypatch.undo()
    result = run_pipeline(config, root, local_locator(tmp_path), log=lambda _m: None, progress=False)
    policy = result["stages"]["policy"]
    assert policy["earlier_sessions_s"] == round(first_session, 2) and policy["seconds"] > first_session


def test_a_metaworld_task_built_on_demand_uses_its_presets_cache_file_only(tmp_path, monkeypatch):
    task = get_task("door-open")
    locator = DataLocator(search_path=(), cache_dir=tmp_path)
    other = cache_path(tmp_path, task.name, "0ther0recipe", 0)  # built by hand with other settings, newest file
    other.parent.mkdir(parents=True)
    other.write_bytes(b"not read")
    built: list[Path] = []
    monkeypatch.setattr(pipeline_module, "build_metaworld", lambda name, out, config, seed, progress:
                        built.append(out) or out.write_bytes(b"built"))
    path = pipeline_module.find_or_build_dataset(task, locator, progress=False)
    assert path == cache_path(tmp_path, task.name, pipeline_module.data_recipe(task), 0) and built == [path]
    assert pipeline_module.find_or_build_dataset(task, locator, progress=False) == path and len(built) == 1
    assert pipeline_module.data_recipe(get_task("hopper-medium-replay")) is None
