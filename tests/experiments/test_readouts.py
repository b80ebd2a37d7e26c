"""The readout report: IQL score and fidelity per readout, paired against `last` over matched seeds."""

from __future__ import annotations

import dataclasses
import json

import pytest

from prefmoe.atomic import write_json
from prefmoe.experiments.readouts import readout_choice, readout_rows
from prefmoe.experiments.report import load_sweep, write_report
from tests.experiments.report_fixtures import _record, write_headroom_sweep, write_readout_sweep


def test_each_readout_is_paired_with_last_over_the_same_seeds(tmp_path):
    rows = {(r.model, r.readout): r for r in readout_rows(load_sweep(write_readout_sweep(tmp_path)))}
    window = rows[("prefmoe", "window")]
    assert window.diff == pytest.approx(31.0) and window.matched == 3  # (30, 31, 32) over seeds 0-2
    assert window.diff_ci[0] == pytest.approx(30.0, abs=0.01) and window.diff_ci[1] == pytest.approx(32.0, abs=0.01)
    assert window.fidelity["spearman_step"] == pytest.approx(0.8)
    assert rows[("prefmoe", "last")].diff is None and rows[("prefmoe", "last")].score.mean == pytest.approx(40.0)
    assert rows[("mr", "-")].score.seeds == 3 and rows[("mr", "-")].diff is None  # one reward per transition


def test_a_sweep_that_does_not_vary_the_readout_has_no_readout_section(tmp_path):
    assert readout_rows(load_sweep(write_headroom_sweep(tmp_path))) == []
    assert "## Readouts" not in write_report(tmp_path, tmp_path / "r", plots=False)["report.md"].read_text()


def test_the_report_of_a_readout_sweep_has_the_readout_table(tmp_path):
    md = write_report(write_readout_sweep(tmp_path / "s"), tmp_path / "r", plots=False)["report.md"].read_text()
    assert "## Readouts" in md and "| button-press | prefmoe | window | 3 | 71.0" in md and "+31.0 (3)" in md


def test_the_readout_varies_when_the_last_records_leave_the_field_out_as_the_pipeline_writes_them(tmp_path):
    root = write_readout_sweep(tmp_path)
    for path in (root / "results").glob("*.json"):
        record = json.loads(path.read_text())
        if record["config"].get("readout") == "last":  # a later field at its default is not written
            del record["config"]["readout"]
            path.write_text(json.dumps(record))
    rows = {(r.model, r.readout): r for r in readout_rows(load_sweep(root))}
    assert rows[("prefmoe", "window")].diff == pytest.approx(31.0) and rows[("prefmoe", "last")].score.seeds == 3


def test_columns_name_the_readout_a_cell_used_and_leave_it_out_where_it_means_nothing(tmp_path):
    root = write_readout_sweep(tmp_path)
    for path in (root / "results").glob("*.json"):
        record = json.loads(path.read_text())
        if record["config"].get("readout") == "last" or record["config"]["model"] == "mr":
            record["config"].pop("readout", None)  # as the pipeline writes them: a later field at its default
            path.write_text(json.dumps(record))
    columns = set(load_sweep(root).columns())
    assert {"prefmoe readout=last", "prefmoe readout=window", "mr"} <= columns  # not `readout=default`
    assert not any("default" in c for c in columns)


def _add(root, task: str, model: str, scores: dict[str, list[float]]) -> None:
    for readout, values in scores.items():
        for seed, score in enumerate(values):
            rec = _record(task, model, seed, score, {"readout": readout})
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)


def test_two_relabeling_rewards_of_one_model_are_two_rows_that_never_mix_their_seeds(tmp_path):
    root = write_readout_sweep(tmp_path)  # prefmoe (last, window) and mr on button-press, seeds 0-2
    for seed, (population, majority) in enumerate([(96.0, 100.0), (98.0, 100.0), (100.0, 88.0)]):
        for reward, score in ((None, population), ("majority", majority)):
            for readout in ("last", "window"):
                extra = {"readout": readout, **({} if reward is None else {"relabel_reward": reward})}
                rec = _record("button-press", "prefmoe-annotator", seed, score - (50 if readout == "last" else 0),
                              extra)
                write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    rows = {(r.model, r.readout): r for r in readout_rows(load_sweep(root))}
    assert rows[("prefmoe-annotator", "window")].score.mean == pytest.approx(98.0)
    assert rows[("prefmoe-annotator (majority)", "window")].score.mean == pytest.approx(96.0)
    assert rows[("prefmoe-annotator", "window")].score.seeds == 3 and rows[("prefmoe-annotator", "window")].diff \
        == pytest.approx(50.0)
    gaps = {g.model: g.score for g in readout_choice(load_sweep(root)).mr_gaps}
    assert gaps["prefmoe-annotator"] == pytest.approx(98.0) and gaps["prefmoe-annotator (majority)"] == \
        pytest.approx(96.0)


def test_the_readout_choice_is_the_best_mean_and_sequence_models_are_held_against_mr(tmp_path):
    choice = readout_choice(load_sweep(write_readout_sweep(tmp_path)))
    assert choice.pairs == 1 and choice.means == pytest.approx({"last": 40.0, "window": 71.0})
    assert choice.best == "window" and [(m.model, m.chosen, m.against_best) for m in choice.models] == [
        ("prefmoe", "window", None)]
    (gap,) = choice.mr_gaps  # window 70 / 71 / 72 against MR's 90 on the same seeds
    assert (gap.task, gap.model, gap.readout, gap.matched) == ("button-press", "prefmoe", "window", 3)
    assert gap.gap == pytest.approx(-19.0) and not gap.within and gap.verdict == "no: below"
    assert gap.ci[0] == pytest.approx(-20.0, abs=0.01) and gap.ci[1] == pytest.approx(-18.0, abs=0.01)
    md = write_report(tmp_path, tmp_path / "r", plots=False)["report.md"].read_text()
    assert "the data choose **`window`**" in md and "| button-press | prefmoe | window | 71.0 | 90.0 | -19.0 | 3" in md
    assert md.count("| no: below |") == 1
    above = dataclasses.replace(gap, score=gap.mr + 10.7)  # more than 10 above MR is no shortfall, and says so
    assert (above.within, above.verdict) == (False, "no: above")
    assert dataclasses.replace(gap, score=gap.mr - 10.0).verdict == "yes"


def test_a_model_keeps_its_own_readout_only_where_it_beats_the_overall_choice_over_matched_runs(tmp_path):
    root = write_readout_sweep(tmp_path)  # prefmoe: last 40, window 70-72
    _add(root, "button-press", "pt", {"last": [90.0, 91.0, 92.0], "window": [50.0, 50.0, 50.0]})
    _add(root, "window-close", "pt", {"last": [80.0]})  # not every readout: left out of the balanced means
    choice = readout_choice(load_sweep(root))
    assert choice.pairs == 2 and choice.means == pytest.approx({"last": 65.5, "window": 60.5})
    models = {m.model: m for m in choice.models}
    assert choice.best == "last" and models["pt"].chosen == "last" and models["pt"].tasks == 1
    assert models["prefmoe"].own_best == "window" and models["prefmoe"].chosen == "window"  # +31 [30, 32]
    assert models["prefmoe"].against_best[0] == pytest.approx(31.0) and models["prefmoe"].against_best[2] == 3
    assert models["prefmoe"].against_best[1][0] > 0


def test_an_own_best_readout_that_is_not_clearly_better_gives_way_to_the_overall_choice(tmp_path):
    root = write_readout_sweep(tmp_path)
    _add(root, "button-press", "pt", {"last": [100.0, 55.0, 100.0], "window": [80.0, 80.0, 80.0]})  # +5 by chance
    choice = readout_choice(load_sweep(root))
    pt = next(m for m in choice.models if m.model == "pt")
    assert choice.best == "window" and pt.own_best == "last" and pt.against_best[1][0] <= 0 and pt.chosen == "window"


def test_the_choice_compares_the_grids_readouts_and_names_a_trial_beyond_them(tmp_path):
    root = write_readout_sweep(tmp_path)  # prefmoe: last 40, window 70-72
    _add(root, "button-press", "prefmoe", {"window-full": [99.0]})  # one trial cell, outside the grid
    write_json(root / "spec.json", {"name": "mini-readout", "vary": "readout",
                                    "grids": [{"task": ["button-press"], "readout": ["last", "window"]}]})
    choice = readout_choice(load_sweep(root))
    assert choice.pairs == 1 and set(choice.means) == {"last", "window"} and choice.beyond == ["window-full"]
    assert choice.best == "window"
    md = write_report(root, tmp_path / "r", plots=False)["report.md"].read_text()
    assert "Left out: `window-full` (cells run beyond the spec's grid" in md
    assert "| button-press | prefmoe | window-full | 1 | 99.0" in md  # still in the readout table
    write_json(root / "spec.json", {"name": "mini-readout", "vary": "readout"})  # no grid: every readout counts
    unbounded = readout_choice(load_sweep(root))
    assert set(unbounded.means) == {"last", "window", "window-full"} and unbounded.beyond == []


def test_no_readout_choice_without_a_pair_that_has_every_readout(tmp_path):
    _add(tmp_path, "button-press", "pt", {"last": [90.0]})
    _add(tmp_path, "button-press", "prefmoe", {"window": [70.0]})
    write_json(tmp_path / "spec.json", {"name": "mini-readout", "vary": "readout"})
    assert readout_choice(load_sweep(tmp_path)) is None


def test_a_reward_model_read_with_several_readouts_counts_once_in_the_reward_and_routing_tables(tmp_path):
    from prefmoe.experiments.report_tables import reward_metric_rows

    rows = reward_metric_rows(load_sweep(write_readout_sweep(tmp_path / "s")))
    assert [(r["column"], r["n"]) for r in rows] == [("mr", 3), ("prefmoe", 3)]  # not once per readout column
    md = write_report(tmp_path / "s", tmp_path / "r", plots=False)["report.md"].read_text()
    assert "| button-press | prefmoe | 3 |" in md and "prefmoe readout=window | 3 | 70.0" not in md
