"""The router section of a report: per crowd and model, routing against the null, accuracy and diagnostics, and
which models route by issue 19's bar."""

from __future__ import annotations

import pytest

from prefmoe.atomic import write_json
from prefmoe.experiments.report import load_sweep, write_report
from prefmoe.experiments.router_report import router_rows
from tests.experiments.report_fixtures import _record, routing_block, write_router_sweep


def test_router_rows_count_seeds_above_the_null_and_call_routing_only_when_every_seed_routes(tmp_path):
    rows = {(r.crowd, r.model): r for r in router_rows(load_sweep(write_router_sweep(tmp_path)))}
    sharp_switch = rows[("switch / by-feature", "prefmoe-router-sharp")]
    assert sharp_switch.seeds == 3 and sharp_switch.above_null["type"] == 3 and sharp_switch.routes
    sharp_random = rows[("types / random", "prefmoe-router-sharp")]
    assert sharp_random.above_null["type"] == 2 and not sharp_random.routes
    paper = rows[("switch / by-feature", "prefmoe")]
    assert not paper.routes and paper.means["mutual_information"] == pytest.approx(0.002)
    assert paper.means["router_to_experts"] == pytest.approx(0.01)
    mmt = rows[("switch / by-feature", "prefmmt")]
    assert mmt.means["mutual_information"] is None and mmt.means["val_accuracy"] == pytest.approx(0.8)


def test_report_has_a_router_section_naming_the_routing_models_per_crowd(tmp_path):
    text = write_report(write_router_sweep(tmp_path / "sw"), plots=False)["report.md"].read_text()
    assert "## Router" in text
    assert "- switch / by-feature: routes (MI >= 0.1 and AMI(type) above the null in every seed): " \
           "prefmoe-router-sharp" in text
    assert "- types / random: no model routes" in text
    assert "| hopper-medium-replay | switch / by-feature | prefmoe-router-sharp | 3 | 80.0 | 90.0 | 70.0 | 0.3000 " \
           "| 0.400 (3) |" in text


def test_a_sweep_without_router_diagnostics_has_no_router_section(tmp_path):
    from tests.experiments.report_fixtures import write_table_sweep

    assert router_rows(load_sweep(write_table_sweep(tmp_path / "t"))) == []


def test_a_reward_model_shared_by_readout_cells_counts_once_and_other_k_stays_apart(tmp_path):
    root = tmp_path / "sw"
    for seed in range(2):
        for extra in ({"readout": "last"}, {"readout": "window"}, {"experts": 2}):
            reward = {"val_accuracy": 0.8, "gt_accuracy": 0.7, "bayes_ceiling": 0.9,
                      "routing": routing_block(0.002 if "readout" in extra else 0.2, 0.0, 0.01)}
            rec = _record("button-press", "prefmoe", seed, None, {"crowd": "mixed", "assignment": "random", **extra},
                          reward=reward)
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    rows = {r.model: r for r in router_rows(load_sweep(root))}
    assert set(rows) == {"prefmoe K=default", "prefmoe K=2"}
    assert rows["prefmoe K=default"].seeds == 2 and rows["prefmoe K=2"].seeds == 2  # not 4: one model per seed
    assert rows["prefmoe K=2"].means["mutual_information"] == pytest.approx(0.2)
