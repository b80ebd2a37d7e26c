"""Experiment specs: packaged grids resolve to the paper's cells; cell ids are pure functions of the config."""

from __future__ import annotations

import json
import re

import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.experiments.spec import (
    cell_parts,
    load_spec,
    parse_assignment,
    parse_spec,
    resolve_cells,
    reward_id,
    spec_names,
)
from prefmoe.models.registry import default_readout


def test_packaged_specs_are_table1_experts_noise_and_annotators():
    assert {"table1", "experts", "noise", "annotators"} <= set(spec_names())


def test_table1_crosses_13_tasks_eleven_methods_and_three_seeds_with_the_papers_crowd_sizes():
    cells = resolve_cells(load_spec("table1"), {"preset": "smoke", "threads": 1})
    assert len(cells) == 13 * 11 * 3
    assert {c.config.model for c in cells} == {"mr", "rime", "pt", "prefmmt", "prefmoe", "prefmoe-annotator",
                                               "prefmoe-router-likelihood-sharp", "prefmoe-uniform-likelihood",
                                               "oracle", "bc", "zero"}
    from prefmoe.envs.tasks import get_task

    sizes = {get_task(c.config.task).domain: c.config.crowd_size(get_task(c.config.task)) for c in cells}
    assert sizes == {"locomotion": 100, "antmaze": 100, "metaworld": 10}


def test_experts_spec_varies_k_for_prefmoe_and_holds_both_controls_on_every_table1_task():
    cells = resolve_cells(load_spec("experts"), {"threads": 1})
    assert sorted({c.config.experts for c in cells if c.config.model == "prefmoe"}) == [1, 2, 4]
    assert {"prefmoe-uniform", "prefmmt-wide"} <= {c.config.model for c in cells}
    table1 = {c.config.task for c in resolve_cells(load_spec("table1"), {"threads": 1})}
    for model in ("prefmoe", "prefmoe-uniform", "prefmmt-wide"):  # --tasks picks the ones with headroom
        assert {c.config.task for c in cells if c.config.model == model} == table1
    assert len(cells) == 13 * 5 * 3


def test_the_noise_end_points_are_the_noise_specs_cells_at_flip_0_and_0_3():
    ends = resolve_cells(load_spec("noise-ends"), {"threads": 1, "stage": "all"})
    noise = resolve_cells(load_spec("noise"), {"threads": 1, "stage": "all"})
    assert {c.cell_id for c in ends} == {c.cell_id for c in noise if c.config.flip_rate in (0.0, 0.3)}
    assert len(ends) == 6 * 4 * 2 * 3
    # flip 0 on the default crowd is Table 1's cell, so a noise folder reuses Table 1's runs instead of repeating them
    table1 = {c.cell_id for c in resolve_cells(load_spec("table1"), {"threads": 1})}
    assert {c.cell_id for c in ends if c.config.flip_rate == 0.0} <= table1
    assert not {c.cell_id for c in ends if c.config.flip_rate == 0.3} & table1


def test_cell_id_is_stable_and_changes_with_the_thread_count():
    spec = load_spec("noise")
    a = resolve_cells(spec, {"threads": 1}, tasks=["hopper-medium-replay"], seeds=[0])
    b = resolve_cells(spec, {"threads": 1}, tasks=["hopper-medium-replay"], seeds=[0])
    c = resolve_cells(spec, {"threads": 2}, tasks=["hopper-medium-replay"], seeds=[0])
    assert [x.cell_id for x in a] == [x.cell_id for x in b]
    assert set(x.cell_id for x in a).isdisjoint(x.cell_id for x in c)
    assert len(a) == 4 * 4 and len({x.cell_id for x in a}) == 16


def test_cell_parts_reads_task_model_and_seed_back_from_a_cell_id():
    cells = resolve_cells(load_spec("table1"), {"threads": 1}, tasks=["button-press"], seeds=[2])
    assert [cell_parts(c.cell_id) for c in cells] == [(c.config.task, c.config.model, 2) for c in cells]
    assert [cell_parts(s) for s in ("button-press--mr--s0", "a--b--x1--h", "a--b--s--h", "")] == [None] * 4


def test_task_filter_accepts_aliases_and_overrides_apply_to_every_cell():
    cells = resolve_cells(load_spec("table1"), {"preset": "smoke", "pairs": 40, "threads": 1},
                          tasks=["button-press-v3"], seeds=[7])
    assert {c.config.task for c in cells} == {"button-press"}
    assert {(c.config.pairs, c.config.seed, c.config.preset) for c in cells} == {(40, 7, "smoke")}


def test_a_spec_file_with_an_unknown_field_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"grids": [{"task": "button-press", "modle": "mr"}]}))
    with pytest.raises(PrefMoEError, match=r"mine\.json.*modle"):
        load_spec(path)


@pytest.mark.parametrize(("text", "problem"), [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"seeds": [' + "1" * 5000 + "]}", "Exceeds the limit (4300 digits) for integer string conversion"),
])
def test_a_spec_file_nested_too_deeply_or_with_a_number_too_long_to_read_is_refused_naming_it(tmp_path, text, problem):
    (tmp_path / "s.json").write_text(text)
    with pytest.raises(PrefMoEError, match=rf"s\.json: not valid JSON \({re.escape(problem)}"):
        load_spec(tmp_path / "s.json")


def test_a_user_spec_file_resolves_its_own_grid(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"defaults": {"task": "door-open"}, "grids": [{"model": ["mr", "pt"]}],
                                "seeds": [3, 4]}))
    cells = resolve_cells(load_spec(path), {"threads": 1})
    assert sorted((c.config.model, c.config.seed) for c in cells) == [("mr", 3), ("mr", 4), ("pt", 3), ("pt", 4)]


@pytest.mark.parametrize(("grid", "overrides", "message"), [
    ({"task": 5, "model": "mr"}, {}, r"mine\.json: PipelineConfig: invalid task = 5 \(task must be a string\)"),
    ({"task": "door-open", "model": ["mr", {"k": 1}]}, {}, r"mine\.json: .*invalid model = \{'k': 1\}"),
    ({"task": "door-open", "model": "mr", "pairs": 2.5}, {}, r"mine\.json: .*pairs must be an integer"),
    ({"task": "door-open", "model": "mr", "flip_rate": "high"}, {}, r"mine\.json: .*flip_rate must be a number"),
    ({"task": "door-open", "model": "mr"}, {"pairs": "many"}, r"^--set pairs: .*invalid pairs = 'many'"),
    ({"task": "door-open", "model": "mr"}, {"pairs": 0}, r"^--set pairs: .*invalid pairs = 0"),
])
def test_a_value_of_the_wrong_type_is_one_error_naming_the_spec_file_or_the_set_flag(tmp_path, grid, overrides,
                                                                                    message):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"grids": [grid]}))
    with pytest.raises(PrefMoEError, match=message):
        resolve_cells(load_spec(path), {"threads": 1, **overrides})


@pytest.mark.parametrize("vary", [["pairs"], {"pairs": 1}, 3])
def test_a_vary_that_is_not_a_field_name_is_refused(vary):
    with pytest.raises(PrefMoEError, match="`vary` .* is not a PipelineConfig field"):
        parse_spec({"vary": vary, "grids": [{"task": "door-open", "model": "mr"}]}, "x.json")


def test_unknown_model_in_a_spec_raises_a_prefmoe_error():
    with pytest.raises(PrefMoEError, match="unknown model"):
        resolve_cells(parse_spec({"grids": [{"model": "nope"}]}))


def test_set_assignment_reads_json_values_and_rejects_unknown_fields():
    assert parse_assignment("pairs=500") == ("pairs", 500)
    assert parse_assignment("crowd=mixed") == ("crowd", "mixed")
    assert parse_assignment("flip-rate=0.1") == ("flip_rate", 0.1)
    with pytest.raises(PrefMoEError, match="not a settable"):
        parse_assignment("bogus=1")


def test_reward_stage_leaves_out_oracle_zero_and_bc_which_train_no_reward_model():
    cells = resolve_cells(load_spec("table1"), {"stage": "reward", "threads": 1}, seeds=[0])
    assert {c.config.model for c in cells} == {"mr", "rime", "pt", "prefmmt", "prefmoe", "prefmoe-annotator",
                                               "prefmoe-router-likelihood-sharp", "prefmoe-uniform-likelihood"}


def test_cell_labels_name_the_settings_that_tell_cells_apart():
    from prefmoe.experiments.spec import load_spec, resolve_cells
    from prefmoe.experiments.sweep_data import cell_labels

    cells = resolve_cells(load_spec("experts"), {"threads": 1, "device": "cpu"}, tasks=["hopper-medium-replay"])
    labels = cell_labels(cells)
    prefmoe = sorted(labels[c.cell_id] for c in cells if c.config.model == "prefmoe" and c.config.seed == 0)
    assert len(set(prefmoe)) == len(prefmoe)  # K = 1, 2, 4 (and the others) read differently
    assert any("K=2" in label.split() for label in prefmoe)  # the report's word for the setting
    assert all("seed=" not in label and "threads=" not in label for label in labels.values())


def test_cell_labels_use_the_report_columns_words_and_leave_out_what_means_nothing_for_the_model():
    from prefmoe.experiments.spec import load_spec, resolve_cells
    from prefmoe.experiments.sweep_data import cell_labels

    cells = resolve_cells(load_spec("annotator"), {"threads": 1, "device": "cpu"})
    labels = cell_labels(cells)
    assert not any("=None" in label or "annotators=" in label for label in labels.values())
    words = {c.config.model: set() for c in cells}
    for c in cells:
        words[c.config.model] |= set(labels[c.cell_id].split())
    assert {"crowd=10", "crowd=100", "readout=window"} <= words["prefmoe"]
    assert {"relabel_reward=majority", "relabel_reward=default"} <= words["prefmoe-annotator"]
    assert not any(w.startswith(("readout=", "relabel_reward=")) for w in words["mr"])  # MR reads no window
    reward_words = {w for c in cells if c.config.stage == "reward" for w in labels[c.cell_id].split()}
    assert "stage=reward" in reward_words and not any(w.startswith(("readout=", "relabel_reward="))
                                                      for w in reward_words)  # a reward cell relabels nothing
    readout = resolve_cells(load_spec("readout"), {"threads": 1, "device": "cpu"})
    readout_labels = cell_labels(readout)
    pt = {readout_labels[c.cell_id] for c in readout if c.config.model == "pt"}
    assert pt == {"readout=last", "readout=tiled", "readout=window"}  # `last` left out of the id, not "default"


@pytest.mark.parametrize(("spec", "missing"), [
    ({"name": "x"}, "no task and no model"),
    ({"defaults": {"task": "door-open"}}, "no model"),
    ({"grids": [{"task": "door-open", "model": "mr"}, {"model": "pt"}]}, "no task"),
])
def test_a_spec_whose_cells_name_no_task_or_model_is_an_error_listing_what_is_missing(spec, missing):
    with pytest.raises(PrefMoEError, match=rf"grids\[\d\] gives its cells {missing}; set them in the spec's "
                                           r"`defaults` or in the grid"):
        resolve_cells(parse_spec(spec, "x.json"), {"threads": 1})


def test_a_task_or_model_given_at_run_time_completes_a_spec():
    cells = resolve_cells(parse_spec({"defaults": {"task": "door-open"}}), {"threads": 1, "model": "mr"})
    assert [c.config.model for c in cells] == ["mr"]


def test_annotator_spec_crosses_five_models_two_crowd_sizes_two_assignments_and_adds_button_press_iql():
    cells = resolve_cells(load_spec("annotator"), {"threads": 1})
    reward = [c for c in cells if c.config.stage == "reward"]
    assert len(reward) == 5 * 2 * 2 * 3 and {c.config.task for c in reward} == {"hopper-medium-replay"}
    assert {(c.config.annotators, c.config.assignment) for c in reward} == {
        (10, "random"), (10, "by-content"), (100, "random"), (100, "by-content")}
    iql = [c for c in cells if c.config.stage == "all"]
    assert {c.config.task for c in iql} == {"button-press"} and len(iql) == 4 * 3
    assert {c.config.model for c in iql} == {"mr", "prefmoe", "prefmoe-annotator"}
    majority = [c for c in iql if c.config.relabel_reward == "majority"]
    assert {c.config.model for c in majority} == {"prefmoe-annotator"} and len(majority) == 3
    assert {reward_id(c.config) for c in majority} == {reward_id(c.config) for c in iql
                                                      if c.config.model == "prefmoe-annotator"}
    # the sequence models' IQL cells name the window readout; MR, which reads no window, keeps the default
    assert {(c.config.model, c.config.readout) for c in iql} == {
        ("mr", "last"), ("prefmoe", "window"), ("prefmoe-annotator", "window")}
    assert {c.config.crowd for c in cells} == {"types"}


def test_a_relabel_reward_set_on_a_whole_spec_applies_to_the_models_that_hold_several_rewards():
    cells = resolve_cells(load_spec("annotator"), {"threads": 1, "relabel_reward": "majority"})
    assert {c.config.model for c in cells if c.config.relabel_reward == "majority"} == {"prefmoe-annotator"}
    plain = {c.cell_id for c in resolve_cells(load_spec("annotator"), {"threads": 1})}
    assert {c.cell_id for c in cells if c.config.model == "mr"} <= plain  # MR's cells are the same cells


def test_router_spec_crosses_the_router_variants_and_references_with_three_crowds_and_three_seeds():
    from prefmoe.models.router_variants import ROUTER_VARIANTS

    cells = resolve_cells(load_spec("router"), {"threads": 1})
    models = {"prefmmt", "prefmoe-uniform", "prefmoe-uniform-likelihood", "prefmoe", *ROUTER_VARIANTS}
    crowds = {("switch", "by-feature"), ("types", "by-content"), ("types", "random")}
    assert len(cells) == len(models) * len(crowds) * 3
    assert {c.config.model for c in cells} == models
    assert {(c.config.crowd, c.config.assignment) for c in cells} == crowds
    assert {(c.config.stage, c.config.preset, c.config.task) for c in cells} == {
        ("reward", "cpu", "hopper-medium-replay")}
    assert sorted({c.config.seed for c in cells}) == [0, 1, 2]
    # the references and the paper router on the types crowd are the models sweep's own cells (reusable)
    models_ids = {c.cell_id for c in resolve_cells(load_spec("models"), {"threads": 1})}
    shared = {c.cell_id for c in cells if c.config.crowd == "types" and c.config.model in ("prefmmt", "prefmoe",
                                                                                          "prefmoe-uniform")}
    assert len(shared) == 18 and shared <= models_ids


def test_the_readout_and_stride_leave_the_ids_of_cells_that_read_no_window_unchanged():
    def ids(model: str, **fields) -> str:
        return resolve_cells(parse_spec({"defaults": {"task": "button-press", "model": model}, "grids": [{}]}),
                             {"threads": 1, "device": "cpu", **fields})[0].cell_id

    for model in ("mr", "rime", "oracle", "zero", "bc"):  # Markovian or no reward model: nothing to read out
        assert ids(model) == ids(model, readout="window") == ids(model, relabel_stride=50)
    for model in ("pt", "prefmoe"):
        assert len({ids(model, readout="last"), ids(model, readout="window"),
                    ids(model, readout="last", relabel_stride=50)}) == 3
        assert ids(model) == ids(model, readout=default_readout(model))  # none named: the model's own
    table1 = resolve_cells(load_spec("table1"), {"preset": "cpu", "threads": 1, "device": "cpu",
                                                  "readout": "window"}, tasks=["button-press"], seeds=[0])
    readout = {c.cell_id for c in resolve_cells(load_spec("readout"), {"preset": "cpu", "threads": 1,
                                                                       "device": "cpu"}, tasks=["button-press"])}
    assert {c.config.model for c in table1 if c.cell_id in readout} == {"mr", "oracle", "pt", "prefmmt", "prefmoe"}
