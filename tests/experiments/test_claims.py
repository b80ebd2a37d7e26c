"""The paper's claims against a sweep: the task-stratified bootstrap, Table 1's pairs against the paper's gaps over
the same tasks, the ablation statistics (K gain, retention, loss per flip step, pool-size change) and their verdicts,
and the report's section and claims.csv."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from prefmoe.atomic import write_json
from prefmoe.experiments.claims import Claim, ablation_claims, claims, table1_claims, table1_orderings
from prefmoe.experiments.published import published
from prefmoe.experiments.report import load_sweep, write_report
from prefmoe.experiments.statistics import stratified_bootstrap
from tests.experiments.report_fixtures import _record


def _write(root, task, model, seed, score, extra=None, accuracy=None):
    """A cell with policy score `score`, or (score None) one that stops at a reward model of task-reward accuracy
    `accuracy` percent."""
    reward = None if accuracy is None else {"val_accuracy": 0.7, "gt_accuracy": accuracy / 100.0}
    rec = _record(task, model, seed, score, extra, reward)
    write_json(root / "results" / f"{rec['cell_id']}.json", rec)


def _difference(m):
    return m[..., 0] - m[..., 1]


def test_the_stratified_bootstrap_holds_tasks_fixed_so_a_gap_that_differs_by_task_but_not_by_seed_is_exact():
    # task A's gap is 10 on every seed, task B's 0: the domain gap is 5 whatever seeds are drawn; a bootstrap that
    # pooled the six runs would mix the tasks and give a wide interval
    a = np.array([[10.0, 0.0]] * 3)
    b = np.array([[0.0, 0.0]] * 3)
    point, ci = stratified_bootstrap([a, b], _difference)
    assert point == 5.0 and ci == (5.0, 5.0)


def test_the_stratified_bootstrap_interval_covers_the_point_narrows_with_runs_and_needs_two_runs_somewhere():
    rng = np.random.default_rng(1)
    few = [np.column_stack([rng.normal(3, 2, 3), np.zeros(3)]) for _ in range(2)]
    many = [np.column_stack([rng.normal(3, 2, 30), np.zeros(30)]) for _ in range(2)]
    p_few, (lo_few, hi_few) = stratified_bootstrap(few, _difference)
    p_many, (lo_many, hi_many) = stratified_bootstrap(many, _difference)
    assert lo_few <= p_few <= hi_few and lo_many <= p_many <= hi_many
    assert hi_many - lo_many < hi_few - lo_few
    assert stratified_bootstrap([np.array([[1.0, 0.0]]), np.array([[3.0, 1.0]])], _difference) == (1.5, None)
    # a task with one run cannot show how far its seeds move the average: no interval, however many the others have
    assert stratified_bootstrap([np.array([[1.0, 0.0]]), many[0]], _difference)[1] is None
    with pytest.raises(ValueError):
        stratified_bootstrap([], _difference)


def test_a_ratio_that_some_resample_puts_over_zero_has_no_interval_rather_than_one_from_the_other_resamples():
    groups = [np.array([[0.0, 1.0], [2.0, 1.0], [2.0, 1.0]])]
    point, ci = stratified_bootstrap(groups, lambda m: m[..., 1] / m[..., 0])
    assert point == pytest.approx(0.75) and ci is None


def _table1_sweep(root, gap):
    """button-press and sweep-into x {mr, prefmmt, prefmoe} x 3 seeds: prefmoe = mr + gap (+ seed noise), prefmmt
    between; one rime seed on button-press only."""
    for task in ("button-press", "sweep-into"):
        for seed in range(3):
            _write(root, task, "mr", seed, 50.0 + seed)
            _write(root, task, "prefmmt", seed, 50.0 + gap / 2 + seed)
            _write(root, task, "prefmoe", seed, 50.0 + gap + 2 * seed)
    _write(root, "button-press", "rime", 0, 40.0)
    write_json(root / "spec.json", {"name": "mini-table1"})
    return load_sweep(root)


def test_table1_pairs_compare_our_domain_gap_with_the_papers_over_the_same_tasks(tmp_path):
    found = {c.name: c for c in table1_claims(_table1_sweep(tmp_path, gap=10.0))}
    moe = found["prefmoe minus mr"]
    assert moe.domain == "metaworld" and moe.tasks == ("button-press", "sweep-into") and moe.runs == 6
    assert moe.ours == pytest.approx(11.0)  # 10 plus the seeds' mean extra 1
    paper = np.mean([published(t, "prefmoe")[0] - published(t, "mr")[0] for t in ("button-press", "sweep-into")])
    assert moe.paper == pytest.approx(paper) and moe.direction == 1
    assert moe.verdict == "agrees" and moe.ci[0] > 0
    assert set(found) == {"prefmoe minus prefmmt", "prefmoe minus rime", "prefmoe minus mr", "prefmmt minus rime",
                          "prefmmt minus mr"}  # the paper argues no ordering of RIME and MR
    rime = found["prefmoe minus rime"]  # rime has one run on one task: the pair covers only that
    assert rime.tasks == ("button-press",) and rime.runs == 1 and rime.verdict == "too few runs"
    assert rime.paper == pytest.approx(published("button-press", "prefmoe")[0] - published("button-press", "rime")[0])


def test_a_reversed_ordering_is_called_reversed_and_a_flat_one_not_separated(tmp_path):
    reversed_ = {c.name: c for c in table1_claims(_table1_sweep(tmp_path / "rev", gap=-10.0))}
    assert reversed_["prefmoe minus mr"].verdict == "reversed"
    assert reversed_["prefmoe minus mr"].paper_inside is False
    mixed = tmp_path / "mixed"
    for task in ("button-press", "sweep-into"):
        for seed, noise in enumerate((-6.0, 0.0, 6.0)):
            _write(mixed, task, "mr", seed, 50.0)
            _write(mixed, task, "prefmoe", seed, 50.0 + noise)
    assert {c.name: c.verdict for c in table1_claims(load_sweep(mixed))} == {"prefmoe minus mr": "not separated"}


def test_the_ordering_line_gives_ours_and_the_papers_on_the_same_tasks(tmp_path):
    lines = table1_orderings(_table1_sweep(tmp_path, gap=10.0))
    assert len(lines) == 1
    assert lines[0].startswith("MetaWorld (1 task: button-press): ours prefmoe 62.0 > prefmmt 56.0 > mr 51.0 > "
                               "rime 40.0; ")
    assert "the paper's on the same tasks prefmoe 81.4 > prefmmt 78.6 > mr 66.4 > rime 63.8" in lines[0]


def test_a_sweep_that_varies_a_models_setting_or_stops_at_the_reward_model_makes_no_table1_claim(tmp_path):
    for seed in range(3):
        for flip in (0.0, 0.3):
            _write(tmp_path / "noise", "button-press", "mr", seed, 50.0, {"flip_rate": flip})
            _write(tmp_path / "noise", "button-press", "prefmoe", seed, 60.0, {"flip_rate": flip})
        _write(tmp_path / "reward", "hopper-medium-replay", "mr", seed, None)
        _write(tmp_path / "reward", "hopper-medium-replay", "prefmoe", seed, None)
    assert table1_claims(load_sweep(tmp_path / "noise")) == []
    reward = load_sweep(tmp_path / "reward")
    assert reward.stage == "reward" and table1_claims(reward) == [] and table1_orderings(reward) == []


def test_the_k_gains_are_paired_by_task_and_seed_and_judged_against_the_papers(tmp_path):
    for task in ("hopper-medium-replay", "halfcheetah-medium-replay"):
        for seed in range(3):
            for k, score in ((1, 40.0), (2, 46.0), (4, 45.0)):
                _write(tmp_path, task, "prefmoe", seed, score + seed, {"experts": k})
            _write(tmp_path, task, "prefmoe-uniform", seed, 30.0, {"experts": 4})
    found = {c.name: c for c in ablation_claims(load_sweep(tmp_path))}
    assert set(found) == {"K = 2 minus K = 1", "K = 4 minus K = 2"}
    assert found["K = 2 minus K = 1"].ours == pytest.approx(6.0) and found["K = 2 minus K = 1"].paper == 4.2
    assert found["K = 2 minus K = 1"].verdict == "agrees" and found["K = 2 minus K = 1"].runs == 6
    assert found["K = 4 minus K = 2"].ours == pytest.approx(-1.0) and found["K = 4 minus K = 2"].verdict == "reversed"


def test_noise_retention_its_gap_and_the_loss_per_flip_step(tmp_path):
    for seed in range(3):
        for flip in (0.0, 0.1, 0.2, 0.3):
            _write(tmp_path, "hopper-medium-replay", "prefmoe", seed, 60.0 - 40.0 * flip + seed,
                   {"flip_rate": flip})
            _write(tmp_path, "hopper-medium-replay", "prefmmt", seed, 60.0 - 100.0 * flip + seed,
                   {"flip_rate": flip})
    found = {c.name: c for c in ablation_claims(load_sweep(tmp_path))}
    moe = found["PrefMoE retention at flip +0.3"]
    assert moe.ours == pytest.approx(49.0 / 61.0) and moe.null == 1.0 and moe.verdict == "too few runs"
    assert found["PrefMoE minus PrefMMT retention at flip +0.3"].ours == pytest.approx((49.0 - 31.0) / 61.0)
    assert found["PrefMoE change per +0.1 flip"].ours == pytest.approx(-4.0)
    assert found["PrefMMT change per +0.1 flip"].ours == pytest.approx(-10.0)
    assert "RIME-offline change per +0.1 flip" not in found  # no rime column


def test_a_flat_pool_curve_is_no_change_where_the_paper_claims_none_and_a_fall_agrees_with_a_fall(tmp_path):
    for task in ("hopper-medium-replay", "halfcheetah-medium-replay"):
        for seed, noise in enumerate((-1.0, 0.0, 1.0)):
            for n in (10, 25, 50, 100):
                _write(tmp_path, task, "prefmoe", seed, None, {"subsample": n},
                       accuracy=80.0 + noise * (1 if n == 10 else -1))
                _write(tmp_path, task, "prefmmt", seed, None, {"subsample": n}, accuracy=80.0 - 0.2 * n + noise)
    data = load_sweep(tmp_path)
    assert data.stage == "reward" and data.metric_name.startswith("task-reward accuracy")
    found = {c.name: c for c in ablation_claims(data)}
    assert found["PrefMoE at 100 minus at 10 annotators"].verdict == "no change detected"
    assert found["PrefMoE at 100 minus at 10 annotators"].paper is None
    assert found["PrefMMT at 100 minus at 10 annotators"].ours == pytest.approx(-18.0)
    assert found["PrefMMT at 100 minus at 10 annotators"].verdict == "agrees"
    assert found["PrefMMT at 100 minus at 10 annotators"].metric.startswith("task-reward accuracy")


def test_ablation_claims_outside_gym_policy_scores_carry_only_the_papers_direction_and_drop_undefined_scores(
        tmp_path):
    for seed in range(3):
        for k, score in ((1, 40.0), (2, 46.0), (4, 45.0)):
            _write(tmp_path, "button-press", "prefmoe", seed, score + seed, {"experts": k})
    _write(tmp_path, "window-close", "prefmoe", 0, float("nan"), {"experts": 1})
    _write(tmp_path, "window-close", "prefmoe", 0, 50.0, {"experts": 2})
    found = {c.name: c for c in ablation_claims(load_sweep(tmp_path))}
    gain = found["K = 2 minus K = 1"]
    assert gain.paper is None and gain.direction == 1 and gain.domain == "metaworld"
    assert gain.tasks == ("button-press",)  # window-close's K = 1 score is not a number: no matched run there
    assert gain.ours == pytest.approx(6.0) and gain.ci == pytest.approx((6.0, 6.0))


def test_a_claims_verdict_follows_its_interval_the_null_and_the_papers_direction():
    def claim(direction, ci, null=0.0, runs=6):
        return Claim("x", "metaworld", "c", None, direction, null, 0.0, ci, runs, ("t",), "m")

    assert claim(1, (1.0, 2.0)).verdict == "agrees" and claim(-1, (1.0, 2.0)).verdict == "reversed"
    assert claim(0, (1.0, 2.0)).verdict == "changes" and claim(0, (-1.0, 2.0)).verdict == "no change detected"
    assert claim(-1, (0.8, 0.9), null=1.0).verdict == "agrees" and claim(1, (-1.0, 2.0)).verdict == "not separated"
    assert claim(1, (1.0, 2.0), runs=4).verdict == "too few runs" and claim(1, None).verdict == "too few runs"


def test_the_report_states_the_claims_and_writes_claims_csv_with_the_published_reference_beside_a_readout(
        tmp_path):
    data = _table1_sweep(tmp_path, gap=10.0)
    for task in ("button-press", "sweep-into"):  # a named readout names the model's column, not an ablation
        for seed in range(3):
            _write(tmp_path, task, "pt", seed, 55.0, {"readout": "last"})
    written = write_report(data.root, plots=False)
    md = written["report.md"].read_text()
    assert "## Against the paper" in md and "- Against the paper (" in md
    assert "| prefmoe minus mr | MetaWorld | policy score | +16.4 | +11.0 | +10.3 to +11.7 | 6 (2) | no | agrees |" \
        in md
    assert "PrefMoE (paper)" in md and "### Published reference" in md
    rows = {r["claim"]: r for r in csv.DictReader(written["claims.csv"].read_text().splitlines())}
    assert rows["prefmoe minus mr"]["verdict"] == "agrees" and rows["prefmoe minus mr"]["tasks"] == (
        "button-press sweep-into")
    assert len(claims(load_sweep(data.root))) == len(rows)
