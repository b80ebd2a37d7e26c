"""The headroom report: oracle against the better of zero and BC, per task, with intervals and a verdict."""

from __future__ import annotations

import pytest

from prefmoe.experiments.headroom import headroom_markdown, headroom_rows
from prefmoe.experiments.report import load_sweep, write_report
from prefmoe.experiments.report_plots import score_limits
from tests.experiments.report_fixtures import write_headroom_sweep, write_scores_sweep, write_table_sweep


def test_headroom_is_the_oracle_minus_the_better_no_reward_method_with_a_verdict_per_task(tmp_path):
    rows = {r.task: r for r in headroom_rows(load_sweep(write_headroom_sweep(tmp_path)))}
    bp = rows["button-press"]
    assert bp.headroom == pytest.approx(94.0 - 54.0)  # max(zero 52, BC 54) over three seeds
    assert bp.estimates["oracle"].seeds == 3 and bp.estimates["oracle"].lo < 94.0 < bp.estimates["oracle"].hi
    assert bp.separated is True and bp.verdict == "ranks reward models"
    assert bp.behaviour == pytest.approx(43.0)
    # paired by seed: oracle - max(zero, BC) per seed = 90 - 60, 94 - 54, 98 - 54
    assert bp.paired.mean == pytest.approx(38.0) and bp.paired.seeds == 3 and 0 < bp.paired.lo < 38.0
    assert rows["door-open"].headroom == pytest.approx(-2.0) and rows["door-open"].verdict.startswith("no headroom")
    hopper = rows["hopper-medium-replay"]
    assert hopper.headroom == pytest.approx(8.0)
    assert hopper.verdict == "within 10 of the threshold, seeds oracle 1, zero 1, bc 1: add seeds 1-2"
    assert (hopper.estimates["oracle"].lo, hopper.estimates["oracle"].hi) == (25.0, 35.0)  # the episodes' interval
    assert hopper.paired is None  # one seed: nothing to pair
    walker = rows["walker2d-medium-replay"]
    assert walker.headroom is None and "no dataset found" in walker.verdict


def test_a_sweep_without_reference_methods_has_no_headroom_rows(tmp_path):
    rows = headroom_rows(load_sweep(write_table_sweep(tmp_path)))
    assert rows == []  # oracle but neither zero nor BC: nothing to compare against


def test_the_report_has_a_headroom_section_plot_and_the_command_for_more_seeds(tmp_path):
    written = write_report(write_headroom_sweep(tmp_path / "sweep"), tmp_path / "report")
    md = written["report.md"].read_text()
    assert "## Headroom" in md and "| button-press | 43.0 | 94.0" in md and "**+40.0**" in md
    assert "Tasks that rank reward models: 1 (button-press)" in md
    assert "prefmoe bench headroom --seeds 1 2 --tasks hopper-medium-replay --out FOLDER" in md
    assert "plots/headroom.png" in written and written["plots/headroom.png"].stat().st_size > 10_000
    # the policy scores and the periodic evaluations have figures of their own
    assert {"plots/policy_scores.png", "plots/learning_curves.png"} <= set(written)
    assert "![learning_curves](plots/learning_curves.png)" in md


def test_tasks_of_the_spec_without_any_record_are_listed_as_not_run_yet(tmp_path):
    import json

    root = write_headroom_sweep(tmp_path)
    spec = json.loads((root / "spec.json").read_text())
    spec["cells"] = ["sweep-into--oracle--s0--abc", "sweep-into--bc--s0--def", "button-press--oracle--s0--x"]
    (root / "spec.json").write_text(json.dumps(spec))
    rows = headroom_rows(load_sweep(root))
    assert [r.verdict for r in rows if r.task == "sweep-into"] == ["not run yet"]
    assert [r.task for r in rows][-1] == "sweep-into"  # MetaWorld rows after locomotion, in spec order


def test_the_headroom_plot_draws_a_score_at_the_edge_of_its_interval(tmp_path):
    from prefmoe.experiments.headroom import Estimate, HeadroomRow
    from prefmoe.experiments.report_plots import plot_headroom

    edge = Estimate(0.0, 1e-15, 7.1, 1, 50)  # a Wilson interval at 0 successes, its lower bound rounded above 0
    fig = plot_headroom([HeadroomRow("door-open", 32.0, {"oracle": edge, "zero": edge, "bc": edge}, headroom=0.0)])
    assert len(fig.axes) == 2


def test_score_axes_span_a_success_rate_and_keep_width_when_every_run_scores_the_same():
    assert score_limits("door-open", [0.0, 0.0, 0.0]) == (-2.0, 102.0)  # not matplotlib's -0.04..0.04
    lo, hi = score_limits("hopper-medium-replay", [0.0, 0.0])
    assert lo <= -1.0 and hi >= 1.0
    lo, hi = score_limits("hopper-medium-replay", [16.3, 33.2])
    assert lo < 0.0 < 33.2 < hi < 40.0


def test_a_headroom_whose_seed_intervals_overlap_still_ranks_when_every_seed_agrees(tmp_path):
    # the oracle varies between seeds more than it trails zero and BC on any one seed
    root = write_scores_sweep(tmp_path, {"oracle": [39.4, 37.0, 48.2], "zero": [22.5, 14.6, 18.8],
                                    "bc": [19.4, 16.5, 15.7]})
    row = headroom_rows(load_sweep(root))[0]
    assert row.separated is False and row.headroom == pytest.approx(41.5333 - 18.6333, abs=1e-3)
    assert row.paired.mean == pytest.approx((16.9 + 20.5 + 29.4) / 3) and row.paired.lo > 0
    assert row.verdict == "ranks reward models (paired by seed)"
    md = "\n".join(headroom_markdown([row]))
    assert "| paired by seed |" in md and "+22.3 [+6.3, +38.3] (3 s.)" in md


def test_a_paired_headroom_uses_only_the_seeds_every_method_finished_and_can_still_overlap(tmp_path):
    root = write_scores_sweep(tmp_path, {"oracle": [60.0, 30.0, 80.0], "zero": [22.0, 30.0, 20.0], "bc": [18.0, 25.0]})
    row = headroom_rows(load_sweep(root))[0]
    assert row.paired.seeds == 2 and row.paired.mean == pytest.approx((38.0 + 0.0) / 2)  # seed 2 has no BC
    assert row.paired.lo < 0 and row.verdict == "ranks reward models (intervals overlap)"


def test_a_method_that_only_failed_is_left_out_of_the_paired_headroom_as_of_the_floor(tmp_path):
    from prefmoe.atomic import write_json
    from tests.experiments.report_fixtures import _record

    root = write_scores_sweep(tmp_path, {"oracle": [60.0, 50.0, 80.0], "zero": [22.0, 30.0, 20.0]})
    failed = _record("hopper-medium-replay", "bc", 0, None, {"stage": "all"})
    write_json(root / "failures" / "bc.json", {"cell_id": failed["cell_id"], "status": "failed",
                                                 "config": failed["config"], "error": "PrefMoEError: boom"})
    row = headroom_rows(load_sweep(root))[0]
    assert row.estimates["bc"] is None and row.headroom == pytest.approx(190.0 / 3 - 24.0)
    assert row.paired is not None and row.paired.seeds == 3 and row.paired.mean == pytest.approx(row.headroom)


def test_a_success_rates_seed_interval_stays_within_0_and_100_and_a_normalized_score_is_not_cut():
    from prefmoe.experiments.headroom import estimate
    from prefmoe.experiments.sweep_data import Row

    def rows(metric: str, scores: list[float]) -> list[Row]:
        return [Row(f"c{i}", "done", {}, score=s, evaluation={"metric": metric, "score": s, "episodes": 50})
                for i, s in enumerate(scores)]

    rate = estimate(rows("success_rate", [0.0, 0.0, 60.0]))  # t interval 20 +- 86: past both ends
    assert rate.mean == pytest.approx(20.0) and (rate.lo, rate.hi) == (0.0, 100.0)
    top = estimate(rows("success_rate", [100.0, 100.0, 88.0]))
    assert top.hi == 100.0 and top.lo == pytest.approx(96.0 - 17.21, abs=0.01)
    score = estimate(rows("normalized_score", [0.0, 0.0, 60.0]))
    assert score.lo == pytest.approx(20.0 - 86.05, abs=0.01)  # a normalized score can fall below 0
