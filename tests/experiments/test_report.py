"""Reports: the Table 1 layout with best-per-task bold and domain averages, paired comparisons with bootstrap
intervals, missing cells with their reason, and the plots an ablation supports."""

from __future__ import annotations

import csv
import json

import matplotlib.pyplot as plt
import numpy as np

from prefmoe.atomic import write_json
from prefmoe.experiments.report import (
    bootstrap_ci,
    load_sweep,
    main_table,
    paired_comparisons,
    routing_rows,
    table_latex,
    table_markdown,
    write_report,
)
from prefmoe.experiments.report_plots import plot_versus
from prefmoe.experiments.statistics import paired
from tests.experiments.report_fixtures import _record, write_noise_sweep, write_router_sweep, write_table_sweep


def test_main_table_has_mean_std_over_seeds_bold_best_method_and_domain_averages(tmp_path):
    table = main_table(load_sweep(write_table_sweep(tmp_path)))
    cell = table.cells[("hopper-medium-replay", "prefmoe")]
    assert (cell.mean, cell.std, cell.n) == (51.0, 1.0, 3)
    assert cell.best and not table.cells[("hopper-medium-replay", "mr")].best
    assert not table.cells[("hopper-medium-replay", "oracle")].best  # a reference, never bold
    assert table.averages[("metaworld", "prefmoe")].mean == 51.0
    md = table_markdown(table)
    assert "**51.0 ± 1.0**" in md
    # the paper's PrefMoE beside it, averaged over the same tasks as the row (hopper-medium-replay's 85.8 alone)
    assert "| *D4RL Locomotion average (1 task)* | 41.0 ± 1.0 | **51.0 ± 1.0** | 71.0 ± 1.0 | 85.8 |" in md
    assert md.index("| mr |") < md.index("prefmoe") < md.index("oracle")


def test_cells_that_stop_at_the_reward_model_stay_out_of_a_policy_sweeps_main_table(tmp_path):
    root = write_table_sweep(tmp_path / "sw")
    for seed in range(3):  # reward-stage cells of another task and another model beside the policy cells
        for model in ("pt", "mr"):
            rec = _record("halfcheetah-medium-replay", model, seed, None)
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    table = main_table(load_sweep(root))
    assert "halfcheetah-medium-replay" not in table.tasks and not any(c.startswith("pt") for c in table.columns)
    prefmoe = next(c for c in table.columns if c.split()[0] == "prefmoe")  # `prefmoe stage=all`: stage varies
    assert table.reward_only == 6 and table.averages[("metaworld", prefmoe)].mean == 51.0
    md = write_report(root, plots=False)["report.md"].read_text()
    assert "the 6 cells that stop at the reward model are in the reward-model tables" in md


def test_missing_cells_are_marked_with_their_reason(tmp_path):
    data = load_sweep(write_table_sweep(tmp_path))
    table = main_table(data)
    assert table.cells[("antmaze-medium-play", "mr")].note == "missing"
    assert "no AntMaze builder yet" in table.notes["antmaze-medium-play"]


def test_paired_comparison_of_prefmoe_against_a_baseline_matches_seeds_and_tasks(tmp_path):
    paired = paired_comparisons(load_sweep(write_table_sweep(tmp_path)))
    assert [(p["model"], p["baseline"]) for p in paired] == [("prefmoe", "mr")]
    p = paired[0]
    assert p["n_pairs"] == 6 and p["mean_diff"] == 10.0 and p["tasks_won"] == 2
    assert p["ci95"] == [10.0, 10.0]


def test_bootstrap_interval_covers_the_mean_and_narrows_with_more_pairs():
    rng = np.random.default_rng(0)
    small, large = rng.normal(1.0, 1.0, 10), rng.normal(1.0, 1.0, 1000)
    lo_s, hi_s = bootstrap_ci(small)
    lo_l, hi_l = bootstrap_ci(large)
    assert lo_s < small.mean() < hi_s and lo_l < large.mean() < hi_l
    assert hi_l - lo_l < hi_s - lo_s


def test_a_paired_difference_uses_only_the_runs_both_sides_have_in_key_order_and_no_interval_from_one():
    diff = paired({("b", 1): 5.0, ("a", 2): 3.0, ("a", 0): 4.0, ("c", 0): 9.0}, {("a", 0): 1.0, ("b", 1): 1.0,
                                                                                 ("a", 2): 2.0, ("d", 0): 0.0})
    assert diff.keys == (("a", 0), ("a", 2), ("b", 1)) and diff.diffs.tolist() == [3.0, 1.0, 4.0]
    assert (diff.n, diff.mean) == (3, 8.0 / 3) and diff.ci is not None and diff.ci[0] < diff.mean < diff.ci[1]
    one = paired({0: 2.0, 1: 7.0}, {1: 1.0})
    assert (one.n, one.mean, one.ci) == (1, 6.0, None)
    assert paired({0: 1.0}, {1: 1.0}).n == 0


def test_latex_table_bolds_the_best_and_carries_the_reference_column(tmp_path):
    tex = table_latex(main_table(load_sweep(write_table_sweep(tmp_path))), "cap")
    assert "\\textbf{51.0$\\pm$1.0}" in tex and "PrefMoE (paper)" in tex and "\\bottomrule" in tex
    assert "\\textit{MetaWorld average} & 41.0$\\pm$1.0 & \\textbf{51.0$\\pm$1.0} & 71.0$\\pm$1.0 & 81.4 \\\\" in tex


def test_reports_name_no_folder_of_the_machine_that_ran_the_sweep(tmp_path):
    root = write_table_sweep(tmp_path / "sw")
    cell = next((root / "missing").glob("*.json"))
    record = {**json.loads(cell.read_text()), "reason": (
        "no dataset for task antmaze-medium-play (looked for antmaze-medium-play.hdf5 in /srv/secret/data, "
        "/home/me/.cache/prefmoe/datasets); set PREFMOE_DATA to a folder holding it")}
    write_json(cell, record)
    written = write_report(root, plots=False)
    text = written["report.md"].read_text() + written["cells.csv"].read_text()
    assert str(tmp_path) not in text and "/srv/secret" not in text and "/home/me" not in text
    assert "no dataset for task antmaze-medium-play; set PREFMOE_DATA" in written["report.md"].read_text()


def test_report_writes_markdown_latex_csv_and_png_plots_with_the_published_caveat(tmp_path):
    written = write_report(write_table_sweep(tmp_path / "sw"))
    md = written["report.md"].read_text()
    assert "D4RL v2" in md and "What the numbers show" in md and "prefmoe minus mr: +10.0" in md
    assert "| button-press | 66.4 ± 0.9 | 63.8 ± 4.2 | 78.6 ± 1.5 | 81.4 ± 2.3 |" in md  # published reference
    rows = list(csv.DictReader(written["table.csv"].read_text().splitlines()))
    assert {"hopper-medium-replay", "button-press", "locomotion-average"} <= {r["task"] for r in rows}
    assert written["plots/routing.png"].read_bytes()[:4] == b"\x89PNG"
    assert "plots/reward_metrics.png" in written


def test_noise_sweep_plots_score_and_retention_against_the_flip_rate(tmp_path):
    data = load_sweep(write_noise_sweep(tmp_path / "sw"))
    assert data.varying == ["flip_rate"]
    assert {r.column for r in data.rows} == {"mr flip=0", "mr flip=0.2", "prefmoe flip=0", "prefmoe flip=0.2"}
    written = write_report(tmp_path / "sw")
    assert {"plots/score_vs_flip_rate.png", "plots/retention_vs_flip_rate.png"} <= set(written)
    missing = {"cell_id": "walker2d-medium-replay--mr--s0--flip0", "status": "missing", "reason": "no dataset",
               "config": {**data.rows[0].config, "task": "walker2d-medium-replay"}}
    write_json(tmp_path / "sw" / "missing" / f"{missing['cell_id']}.json", missing)
    fig = plot_versus(load_sweep(tmp_path / "sw"), "flip_rate")
    title = fig.axes[0].get_title()
    plt.close(fig)
    assert title == "locomotion (1 task)"  # the task without data is not counted
    assert [p["baseline"] for p in paired_comparisons(data)] == ["mr flip=0", "mr flip=0.2"]


def test_a_reward_stage_sweep_reports_task_reward_accuracy_as_the_main_metric(tmp_path):
    from prefmoe.atomic import write_json

    for seed, gt in ((0, 0.8), (1, 0.9)):
        rec = _record("hopper-medium-replay", "mr", seed, None, reward={"val_accuracy": 0.7, "gt_accuracy": gt})
        write_json(tmp_path / "results" / f"{rec['cell_id']}.json", rec)
    data = load_sweep(tmp_path)
    assert data.stage == "reward"
    assert round(main_table(data).cells[("hopper-medium-replay", "mr")].mean, 6) == 85.0


def test_experts_sweep_pairs_each_k_with_the_controls_and_plots_score_against_k(tmp_path):
    from prefmoe.atomic import write_json

    for model, k in (("prefmoe", 1), ("prefmoe", 2), ("prefmoe", 4), ("prefmoe-uniform", 4), ("prefmmt-wide", 4)):
        for seed in range(2):
            rec = _record("hopper-medium-replay", model, seed, 50.0 + k + seed, {"experts": k})
            write_json(tmp_path / "sw" / "results" / f"{rec['cell_id']}.json", rec)
    data = load_sweep(tmp_path / "sw")
    assert data.columns() == ["prefmmt-wide K=4", "prefmoe-uniform K=4", "prefmoe K=1", "prefmoe K=2", "prefmoe K=4"]
    pairs = {(p["model"], p["baseline"]): p["mean_diff"] for p in paired_comparisons(data)}
    assert pairs[("prefmoe K=1", "prefmmt-wide K=4")] == -3.0 and len(pairs) == 6
    assert "plots/score_vs_experts.png" in write_report(tmp_path / "sw")


def test_runs_that_differ_only_in_thread_count_are_separate_columns_not_extra_seeds(tmp_path):
    from prefmoe.atomic import write_json

    for threads in (1, 2):
        rec = _record("hopper-medium-replay", "mr", 0, 40.0 + threads, {"threads": threads})
        write_json(tmp_path / "results" / f"{rec['cell_id']}.json", rec)
    table = main_table(load_sweep(tmp_path))
    assert table.columns == ["mr threads=1", "mr threads=2"]
    assert table.cells[("hopper-medium-replay", "mr threads=1")].n == 1


def test_routing_table_reports_mutual_information_and_the_largest_expert_load_per_column(tmp_path):
    root = write_table_sweep(tmp_path / "sweep")
    rows = routing_rows(load_sweep(root))
    assert {r["column"] for r in rows} == {"prefmoe"}  # only the PrefMoE runs carry routing
    row = next(r for r in rows if r["task"] == "button-press")
    assert row["n"] == 3
    np.testing.assert_allclose([*row["max_load"], *row["ami_type"]], [0.7, 0.0, 0.2, 0.0], atol=1e-12)
    assert row["mutual_information"] is None  # not recorded by these runs: shown as "-", never as 0
    written = write_report(root, tmp_path / "out")
    text = written["report.md"].read_text()
    assert "## Routing" in text and "| button-press | prefmoe | 3 |" in text
    header = written["cells.csv"].read_text().splitlines()[0].split(",")
    assert {"mutual_information", "max_load", "ami_annotator"} <= set(header)


def test_the_routing_plot_averages_a_types_load_over_the_seeds_that_record_it_when_seeds_hold_fewer_experts(
        tmp_path):
    root = write_router_sweep(tmp_path / "sweep")
    for path in root.glob("results/*--s1--*.json"):  # a hand-edited seed: fewer experts per type than seed 0
        record = json.loads(path.read_text())
        if record["result"]["reward"]["routing"] is not None:
            record["result"]["reward"]["routing"]["load_by_type"] = {"0": [1.0], "1": [0.2, 0.3, 0.5]}
            path.write_text(json.dumps(record))
    written = write_report(root, tmp_path / "out")  # raised IndexError
    assert "plots/routing.png" in written


def test_the_annotator_aware_model_is_paired_with_prefmoe_and_every_readout_with_the_markovian_baseline(tmp_path):
    from prefmoe.atomic import write_json

    cells = [("mr", {"readout": "last"}, 90.0), ("pt", {"readout": "last"}, 80.0), ("pt", {"readout": "window"}, 85.0),
             ("prefmoe", {"readout": "last"}, 10.0), ("prefmoe", {"readout": "window"}, 95.0),
             ("prefmoe-annotator", {"readout": "window"}, 97.0),
             ("prefmoe-annotator", {"readout": "window", "relabel_reward": "majority"}, 99.0),
             ("oracle", {"readout": "last"}, 100.0)]
    for model, extra, score in cells:
        for seed in range(2):
            rec = _record("button-press", model, seed, score + seed, extra)
            write_json(tmp_path / "results" / f"{rec['cell_id']}.json", rec)
    pairs = {(p["model"], p["baseline"]): p["mean_diff"] for p in paired_comparisons(load_sweep(tmp_path))}
    annotator, majority = (f"prefmoe-annotator readout=window relabel_reward={r}" for r in ("default", "majority"))
    assert pairs == {
        ("prefmoe readout=last", "mr"): -80.0, ("prefmoe readout=last", "pt readout=last"): -70.0,
        ("prefmoe readout=window", "mr"): 5.0, ("prefmoe readout=window", "pt readout=window"): 10.0,
        (annotator, "mr"): 7.0, (annotator, "pt readout=window"): 12.0, (annotator, "prefmoe readout=window"): 2.0,
        (majority, "mr"): 9.0, (majority, "pt readout=window"): 14.0, (majority, "prefmoe readout=window"): 4.0}


def test_the_stated_ablation_trend_is_the_plotted_one_per_domain_and_per_seed_over_its_tasks(tmp_path):
    from prefmoe.experiments.findings import trend_findings
    from prefmoe.experiments.statistics import trend

    root = write_noise_sweep(tmp_path / "sw")  # hopper: mr 40 / 41 at flip 0, 32 / 33 at flip 0.2
    for flip, scores in ((0.0, (90.0, 80.0)), (0.2, (70.0, 60.0))):  # a MetaWorld task: success %, not normalized
        for seed, score in enumerate(scores):
            rec = _record("button-press", "mr", seed, score, {"flip_rate": flip})
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    extra = _record("walker2d-medium-replay", "mr", 0, 10.0, {"flip_rate": 0.2})  # seed 0 alone on a second task
    write_json(root / "results" / f"{extra['cell_id']}.json", extra)
    data = load_sweep(root)
    series = trend(data, "flip_rate")
    assert series[("locomotion", "mr")][0.2] == {0: 21.0, 1: 33.0}  # seed 0: mean of its two tasks (32, 10)
    assert series[("metaworld", "mr")] == {0.0: {0: 90.0, 1: 80.0}, 0.2: {0: 70.0, 1: 60.0}}
    lines = trend_findings(data)
    assert "mr by flip_rate, locomotion (mean over seeds of each seed's mean over tasks): flip=0 40.5, flip=0.2 27.0." \
        in lines
    assert any(line.startswith("mr by flip_rate, metaworld") and "flip=0 85.0, flip=0.2 65.0" in line
               for line in lines)  # the domains are not pooled
