from __future__ import annotations

import os

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.unirlhf import find_label_sets, import_unirlhf
from tests.conftest import make_dataset
from tests.prefs.unirlhf_files import dump_pickle, write_unirlhf


def test_import_maps_qlearning_indices_to_the_full_order(toy_dataset, tmp_path):
    files = write_unirlhf(tmp_path, toy_dataset)
    pool = import_unirlhf(tmp_path, toy_dataset)
    np.testing.assert_array_equal(pool.start0, files["idx"][files["q1"]])
    np.testing.assert_array_equal(pool.start1, files["idx"][files["q2"]])
    assert pool.segment_len == 8
    pool.validate(toy_dataset)


def test_import_translates_crowd_labels(toy_dataset, tmp_path):
    files = write_unirlhf(tmp_path, toy_dataset)
    pool = import_unirlhf(tmp_path, toy_dataset)
    expected = np.where(files["human"] == -1, 0.5, files["human"])
    np.testing.assert_array_equal(pool.label, expected)
    assert (pool.annotator == -1).all()


def test_teacher_labels_are_joined_on_the_index_pair_not_the_row(toy_dataset, tmp_path):
    files = write_unirlhf(tmp_path, toy_dataset)
    pool = import_unirlhf(tmp_path, toy_dataset)
    np.testing.assert_array_equal(pool.gt_label, files["gt"])
    assert pool.metadata["provenance"]["n_without_teacher"] == 0


def test_import_without_teacher_has_no_ground_truth(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset, teacher=False)
    pool = import_unirlhf(tmp_path, toy_dataset)
    assert pool.gt_label is None and not pool.has_ground_truth


def test_teacher_in_another_folder(toy_dataset, tmp_path):
    files = write_unirlhf(tmp_path / "both", toy_dataset)
    crowd, teach = tmp_path / "crowd", tmp_path / "teacher"
    crowd.mkdir()
    teach.mkdir()
    for f in (tmp_path / "both").iterdir():
        f.rename((teach if "scripted" in f.name else crowd) / f.name)
    pool = import_unirlhf(crowd, toy_dataset, teacher_dir=teach)
    np.testing.assert_array_equal(pool.gt_label, files["gt"])


def test_segment_length_option_overrides_the_file_name(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset, segment_len=8)
    assert import_unirlhf(tmp_path, toy_dataset, segment_len=4).segment_len == 4


def test_file_name_without_length_needs_the_option(toy_dataset, tmp_path):
    rng = np.random.default_rng(0)
    for name in ("indices_1_x", "indices_2_x"):
        dump_pickle(tmp_path / f"{name}.pkl", rng.integers(0, 20, 5))
    dump_pickle(tmp_path / "human_label_x.pkl", np.zeros(5, np.int64))
    with pytest.raises(PrefMoEError, match="no len_<L> in the file name"):
        import_unirlhf(tmp_path, toy_dataset)
    assert import_unirlhf(tmp_path, toy_dataset, segment_len=5).n_labels == 5


def test_pairs_crossing_an_episode_end_are_dropped_or_refused(toy_dataset, tmp_path):
    files = write_unirlhf(tmp_path, toy_dataset, teacher=False)
    q1 = files["q1"].copy()
    q1[0] = 37  # qlearning rows 37..44 skip the dropped timeout step at full row 39
    dump_pickle(next(tmp_path.glob("indices_1_*.pkl")), q1)
    pool = import_unirlhf(tmp_path, toy_dataset)
    assert pool.n_labels == 29 and pool.metadata["provenance"]["n_dropped_crossing"] == 1
    with pytest.raises(PrefMoEError, match="crosses an episode end"):
        import_unirlhf(tmp_path, toy_dataset, on_crossing="error")


def test_indices_outside_the_dataset_are_refused(toy_dataset, tmp_path):
    files = write_unirlhf(tmp_path, toy_dataset, teacher=False)
    q2 = files["q2"].copy()
    q2[3] = 10_000
    dump_pickle(next(tmp_path.glob("indices_2_*.pkl")), q2)
    with pytest.raises(PrefMoEError, match="indices_2_.*segment 3 starts at qlearning index 10000"):
        import_unirlhf(tmp_path, toy_dataset)


@pytest.mark.parametrize(("index", "message"), [
    (np.int64(2**63 - 1), "segment 3 starts at qlearning index 9223372036854775807 with length 8, outside"),
    (np.int64(2**63 - 8), "segment 3 starts at qlearning index 9223372036854775800 with length 8, outside"),
    (np.uint64(2**64 - 1), "start index 3 is 18446744073709551615, beyond the rows of any dataset"),
    (np.float64(1e300), "start index 3 is 1e[+]300, beyond the rows of any dataset"),
    (np.float64(2.0**63), "start index 3 is 9.223372036854776e[+]18, beyond the rows of any dataset"),
])
def test_an_index_near_or_past_the_integer_limit_is_refused_naming_the_file(toy_dataset, tmp_path, index, message):
    files = write_unirlhf(tmp_path, toy_dataset, teacher=False)
    q2 = files["q2"].astype(type(index))
    q2[3] = index
    dump_pickle(next(tmp_path.glob("indices_2_*.pkl")), q2)
    with pytest.raises(PrefMoEError, match=f"indices_2_.*{message}"):
        import_unirlhf(tmp_path, toy_dataset)


def test_crowd_label_outside_0_1_minus1_is_refused(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset, teacher=False)
    dump_pickle(next(tmp_path.glob("human_label_*.pkl")), np.full(30, 2))
    with pytest.raises(PrefMoEError, match="crowd labels must be 0, 1 or -1"):
        import_unirlhf(tmp_path, toy_dataset)


def test_length_mismatch_between_files_is_refused(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset, teacher=False)
    dump_pickle(next(tmp_path.glob("human_label_*.pkl")), np.zeros(12, np.int64))
    with pytest.raises(PrefMoEError, match="12 labels, but 30 and 30 start indices"):
        import_unirlhf(tmp_path, toy_dataset)


def test_several_crowd_sets_need_match(toy_dataset, tmp_path):
    write_unirlhf(tmp_path / "a", toy_dataset, teacher=False)
    b = write_unirlhf(tmp_path / "b", toy_dataset, n=12, teacher=False)
    with pytest.raises(PrefMoEError, match="expected one crowd label file, found 2"):
        import_unirlhf(tmp_path, toy_dataset)
    pool = import_unirlhf(tmp_path, toy_dataset, match="num_12")
    np.testing.assert_array_equal(pool.label, np.where(b["human"] == -1, 0.5, b["human"]))


def test_missing_companion_index_file_is_named(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset, teacher=False)
    next(tmp_path.glob("indices_2_*.pkl")).unlink()
    with pytest.raises(PrefMoEError, match="no matching indices_2_"):
        find_label_sets(tmp_path)


def test_empty_folder_is_a_clear_error(toy_dataset, tmp_path):
    with pytest.raises(PrefMoEError, match="no Uni-RLHF label set"):
        import_unirlhf(tmp_path, toy_dataset)


class _Exploit:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_label_file_is_refused_without_side_effects(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset, teacher=False)
    marker = tmp_path.parent / f"{tmp_path.name}-pwned"
    dump_pickle(next(tmp_path.glob("human_label_*.pkl")), _Exploit(str(marker)))
    with pytest.raises(PrefMoEError, match="refused to unpickle GLOBAL .*system"):
        import_unirlhf(tmp_path, toy_dataset)
    assert not marker.exists()


def test_import_onto_the_wrong_dataset_is_refused(tmp_path):
    small = make_dataset(n_episodes=2, length=40)
    write_unirlhf(tmp_path, make_dataset(n_episodes=6, length=40), teacher=False)
    with pytest.raises(PrefMoEError, match="right dataset"):
        import_unirlhf(tmp_path, small)


def _rename_env(folder, old: str, new: str) -> None:
    for f in folder.iterdir():
        f.rename(f.with_name(f.name.replace(old, new)))


def test_labels_whose_file_names_name_another_environment_are_refused(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset)
    _rename_env(tmp_path, "toy-v0", "walker2d-medium-replay-v2")
    with pytest.raises(PrefMoEError, match=r"_label_.*\.pkl: labels for walker2d-medium-replay-v2, but toy is "
                                           r"Toy-v0; .*--allow-env-mismatch"):
        import_unirlhf(tmp_path, toy_dataset)


def test_labels_in_a_folder_named_for_another_task_are_refused(toy_dataset, tmp_path):
    folder = tmp_path / "walker2d-medium-replay-v2_human_labels"
    write_unirlhf(folder, toy_dataset)
    with pytest.raises(PrefMoEError, match=r"folder walker2d-medium-replay-v2_human_labels: labels for "
                                           r"walker2d-medium-replay"):
        import_unirlhf(folder, toy_dataset)


def test_an_environment_mismatch_can_be_allowed_and_is_recorded(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset)
    _rename_env(tmp_path, "toy-v0", "walker2d-medium-replay-v2")
    pool = import_unirlhf(tmp_path, toy_dataset, check_env=False)
    assert pool.n_labels == 30 and pool.metadata["provenance"]["env_checked"] is False


def test_labels_named_for_the_dataset_task_are_accepted(toy_dataset, tmp_path):
    toy_dataset.metadata["task"] = "hopper-medium-replay"
    folder = tmp_path / "hopper-medium-replay-v2"
    write_unirlhf(folder, toy_dataset)
    _rename_env(folder, "toy-v0", "hopper-medium-replay-v2")
    assert import_unirlhf(folder, toy_dataset).n_labels == 30


def test_labels_of_another_dataset_of_the_same_robot_are_refused(toy_dataset, tmp_path):
    toy_dataset.metadata["task"] = "hopper-medium-replay"
    write_unirlhf(tmp_path, toy_dataset)
    _rename_env(tmp_path, "toy-v0", "hopper-medium-v2")
    with pytest.raises(PrefMoEError, match="labels for hopper-medium-v2, but toy is hopper-medium-replay"):
        import_unirlhf(tmp_path, toy_dataset)


@pytest.mark.parametrize("labels", [np.array(1), np.zeros((30, 2, 2)), np.zeros((30, 3))])
def test_label_arrays_of_another_shape_are_a_clear_error(toy_dataset, tmp_path, labels):
    write_unirlhf(tmp_path, toy_dataset, teacher=False)
    dump_pickle(next(tmp_path.glob("human_label_*.pkl")), labels)
    with pytest.raises(PrefMoEError, match=r"human_label_.*\.pkl: "):
        import_unirlhf(tmp_path, toy_dataset)


def test_a_structured_label_array_is_refused(toy_dataset, tmp_path):
    write_unirlhf(tmp_path, toy_dataset, teacher=False)
    dump_pickle(next(tmp_path.glob("human_label_*.pkl")), np.zeros(30, dtype=[("a", "i4"), ("b", "f4")]))
    with pytest.raises(PrefMoEError, match=r"human_label_.*\.pkl: refused to unpickle dtype 'V8'"):
        import_unirlhf(tmp_path, toy_dataset)
