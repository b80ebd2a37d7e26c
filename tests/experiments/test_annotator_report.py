"""The annotator-aware section of a report: accuracy against the ceiling, the gap closed over the best
content-only model of the same setting, AMI against its null, and the relabeling rewards' task-reward accuracy."""

from __future__ import annotations

import pytest

from prefmoe.atomic import write_json
from prefmoe.experiments.annotator_report import annotator_markdown, annotator_rows, expert_names
from prefmoe.experiments.report import load_sweep, write_report
from tests.experiments.report_fixtures import _record, annotator_reward, write_annotator_sweep


def test_gap_closed_is_measured_against_the_best_content_model_of_the_same_setting(tmp_path):
    rows = annotator_rows(load_sweep(write_annotator_sweep(tmp_path / "sw")))
    assert {(r.setting, r.model) for r in rows} == {(f"crowd={n}", m) for n in (10, 100)
                                                   for m in ("pt", "prefmmt", "prefmoe-annotator")}
    aware = [r for r in rows if r.aware]
    assert len(aware) == 2 and all(r.seeds == 3 for r in aware)
    assert abs(aware[0].gap_closed - (0.83 - 0.62) / (0.94 - 0.62)) < 1e-9
    assert all(r.gap_closed is None for r in rows if not r.aware)


def test_ami_counts_only_the_seeds_above_the_permutation_null(tmp_path):
    row = next(r for r in annotator_rows(load_sweep(write_annotator_sweep(tmp_path / "sw"))) if r.aware)
    assert row.ami_type == [0.6, 0.3, 0.55] and row.ami_above_null == 2
    assert abs(row.confident_share - 0.2) < 1e-9
    assert row.reward_gt_accuracy == pytest.approx({"population": 0.95, "rank 1": 0.5})
    md = "\n".join(annotator_markdown([row]))
    assert row.ami_ceiling == pytest.approx(0.52)
    assert ("| 83.0 | 94.0 | 66% | 63.0 | 0.60, 0.30, 0.55 | 0.52 | 2 of 3 | 20.0 | population 95.0; rank 1 50.0 |"
            in md)


def test_a_sweep_without_annotator_aware_cells_has_no_such_section(tmp_path):
    root = tmp_path / "sw"
    rec = _record("hopper-medium-replay", "prefmmt", 0, None, reward=annotator_reward(0.62, 0.76))
    write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    assert annotator_rows(load_sweep(root)) == []
    assert "Annotator-aware models" not in write_report(root, plots=False)["report.md"].read_text()


def test_experts_are_averaged_under_the_group_of_types_they_hold_not_their_index(tmp_path):
    root = tmp_path / "sw"
    # types 0 and 1 form one group (the labels cannot tell them apart); seed 0 puts them on expert 0 and type 2 on
    # expert 1; seed 1 the other way round; seed 2 all three on expert 0 (two thirds of the group) and expert 1 empty
    layouts = {0: ([0, 0, 1], {"expert-0": 0.9, "expert-1": 0.3}), 1: ([1, 1, 0], {"expert-0": 0.4, "expert-1": 0.8}),
               2: ([0, 0, 0], {"expert-0": 0.7, "expert-1": 0.5})}
    for seed, (experts, gt) in layouts.items():
        annotators = [{"id": i, "type": i, "expert": e} for i, e in enumerate(experts)]  # annotator i has type i
        block = {"annotators": annotators, "population": [0.6, 0.4], "type_groups": [0, 0, 1],
                 "rewards": {"population": {"gt_accuracy": 0.9}, **{k: {"gt_accuracy": v} for k, v in gt.items()}}}
        rec = _record("hopper-medium-replay", "prefmoe-annotator", seed, None, reward=annotator_reward(0.8, 0.9, block))
        write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    (row,) = annotator_rows(load_sweep(root))
    assert row.reward_gt_accuracy == pytest.approx({"population": 0.9, "no annotator": 0.5, "types 0+1": 0.8,
                                                    "types 2": 0.35})
    assert row.reward_seeds == {"population": 3, "no annotator": 1, "types 0+1": 3, "types 2": 2}
    assert "types 2 35.0 (2 of 3 seeds)" in "\n".join(annotator_markdown([row]))


def test_an_expert_no_group_of_types_holds_two_thirds_of_is_mixed():
    def block(types: list[int], groups: list[int] | None = None) -> dict:
        out = {"annotators": [{"id": i, "type": t, "expert": 0} for i, t in enumerate(types)],
               "rewards": {"expert-0": {}}}
        return out if groups is None else {**out, "type_groups": groups}

    assert expert_names(block([0, 1, 2])) == {"expert-0": "mixed"}  # each type its own group: a third each
    assert expert_names(block([0, 0, 1])) == {"expert-0": "types 0"}
    assert expert_names(block([0, 1, 2], [0, 0, 1])) == {"expert-0": "types 0+1"}
    assert expert_names(block([4, 4, 5, 0, 3, 3], [0, 1, 2, 3, 0, 0])) == {"expert-0": "types 0+4+5"}  # 4 of 6
    assert expert_names(block([4, 5, 3, 3, 3, 1], [0, 1, 2, 3, 0, 0])) == {"expert-0": "mixed"}  # 3 of 6 at most
    assert expert_names(block([7, 7, 0], [0, 0])) == {"expert-0": "types 7"}  # a type beyond type_groups: its own
    two = {"annotators": [{"id": 0, "type": 0, "expert": 0}, {"id": 1, "type": 0, "expert": 1}],
           "population": [0.2, 0.8], "rewards": {"expert-0": {}, "expert-1": {}}}
    assert expert_names(two) == {"expert-1": "types 0", "expert-0": "types 0 #2"}  # #2: the smaller by weight


def test_without_types_experts_are_named_by_their_population_rank():
    import numpy as np

    from prefmoe.training.routing import membership_report

    memberships = np.array([[0.1, 0.8, 0.1], [0.2, 0.6, 0.2], [0.1, 0.1, 0.8]])
    block = membership_report(np.array([3, 5, 8]), memberships, np.array([0.1, 0.7, 0.2]),
                              types=np.full(3, -1), n_shuffles=5)  # a crowd file: no latent types
    block["rewards"] = {"population": {}, "expert-0": {}, "expert-1": {}, "expert-2": {}}
    assert expert_names(block) == {"expert-1": "rank 1", "expert-2": "rank 2", "expert-0": "rank 3"}
    typed = {"annotators": [{"id": 0, "type": 3, "expert": 2}], "rewards": {"expert-0": {}, "expert-1": {},
                                                                          "expert-2": {}}}
    assert expert_names(typed) == {"expert-0": "no annotator", "expert-1": "no annotator #2", "expert-2": "types 3"}


def test_cells_sharing_a_reward_model_count_once_and_shared_rewards_come_first(tmp_path):
    root = tmp_path / "sw"
    for seed in range(2):
        block = {"population": [0.7, 0.3], "rewards": {"population": {"gt_accuracy": 0.8},
                                                       "majority": {"gt_accuracy": 0.9},
                                                       "expert-0": {"gt_accuracy": 0.9}}}
        for reward in (None, "majority"):  # two IQL cells of one reward model
            extra = {} if reward is None else {"relabel_reward": reward}
            rec = _record("button-press", "prefmoe-annotator", seed, None, extra,
                          reward=annotator_reward(0.8, 0.8, block))
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    (row,) = annotator_rows(load_sweep(root))
    assert row.seeds == 2 and row.setting == ""
    assert list(row.reward_gt_accuracy) == ["population", "majority", "rank 1"]
