from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from prefmoe.data.hdf5 import load_hdf5
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.annotator import ADVERSARIAL, CARELESS
from prefmoe.prefs.corruption import flip_labels
from prefmoe.prefs.crowd import (
    PRESETS,
    build_annotators,
    crowd_config,
    disagreement_sources,
    identifiable_groups,
    label_pairs,
    simulate_pool,
    subsample,
    type_agreement,
    type_frequencies,
)
from prefmoe.prefs.pool import PreferencePool
from prefmoe.prefs.sampling import segment_returns
from prefmoe.prefs.stats import pool_stats
from tests.conftest import SHARED_DATA, requires_shared_data
from tests.prefs.toy_locomotion import make_antmaze_dataset, make_locomotion_dataset


@pytest.fixture(scope="module")
def toy():
    return make_locomotion_dataset(n_episodes=40, length=120, seed=0)


def _agreement(pool: PreferencePool) -> float:
    both = (pool.label != 0.5) & (pool.gt_label != 0.5)
    return float(np.mean(pool.label[both] == pool.gt_label[both]))


def test_every_preset_resolves_to_a_valid_config() -> None:
    for name in PRESETS:
        crowd_config(name).validate()


def test_unknown_preset_setting_or_bad_value_raises() -> None:
    with pytest.raises(PrefMoEError, match="unknown crowd preset"):
        crowd_config("nope")
    with pytest.raises(PrefMoEError, match="unknown crowd setting"):
        crowd_config("mixed", colour=1)
    with pytest.raises(PrefMoEError, match="mistake"):
        crowd_config("mixed", mistake=1.5)
    with pytest.raises(PrefMoEError, match="redundancy"):
        crowd_config("mixed", n_annotators=3, redundancy=4)


def test_mixed_crowd_is_in_the_calibrated_ranges_on_toy_data(toy) -> None:
    pool = simulate_pool(toy, crowd_config("mixed", seed=3), 2000, 50)
    stats = pool_stats(pool)
    assert 0.02 <= stats["tie_rate"] <= 0.15
    assert 0.6 <= stats["gt_agreement"] <= 0.86
    assert 0.45 <= stats["position_bias"] <= 0.55


def test_one_type_perfectly_rational_crowd_agrees_with_the_teacher(toy) -> None:
    pool = simulate_pool(toy, crowd_config("oracle", seed=1), 1000, 40)
    assert _agreement(pool) >= 0.99
    assert set(np.unique(pool.annotator_type)) == {0}


def test_types_preset_agrees_less_and_within_type_beats_between_type(toy) -> None:
    oracle = simulate_pool(toy, crowd_config("oracle", seed=2), 1000, 40)
    types = simulate_pool(toy, crowd_config("types", seed=2, redundancy=3), 1000, 40)
    assert _agreement(types) < _agreement(oracle) - 0.08
    stats = pool_stats(types)
    assert stats["within_type_agreement"] > stats["between_type_agreement"] + 0.1
    assert disagreement_sources(types)["type_share"] > 0.6


def test_presets_with_matched_agreement_differ_in_the_cause_of_disagreement(toy) -> None:
    sources = {p: disagreement_sources(simulate_pool(toy, crowd_config(p, seed=4), 2000, 50))
               for p in ("flip", "types", "types-drift", "mixed")}
    assert sources["flip"]["type_share"] == 0.0 and sources["flip"]["shares"]["noise"] == 1.0
    assert sources["types"]["type_share"] > 0.6
    assert sources["types-drift"]["shares"]["inconsistency"] > 0.3
    assert 0.05 < sources["mixed"]["type_share"] < 0.6
    assert sources["mixed"]["shares"]["careless"] > 0.0


def test_crowds_nest_and_larger_pools_hold_more_types() -> None:
    config = crowd_config("mixed", seed=5, n_annotators=100)
    big = build_annotators(config, 6)
    small = build_annotators(dataclasses.replace(config, n_annotators=10), 6)
    for a, b in zip(small, big[:10], strict=True):
        assert (a.type, a.kind, a.beta) == (b.type, b.kind, b.beta)
        np.testing.assert_array_equal(a.weights, b.weights)
    n_types = [len({a.type for a in big[:n]}) for n in (10, 25, 50, 100)]
    assert n_types == sorted(n_types) and n_types[0] < n_types[-1]


def test_type_frequencies_are_long_tailed() -> None:
    f = type_frequencies(crowd_config("mixed"))
    assert np.all(np.diff(f) < 0) and f.sum() == pytest.approx(1.0)
    assert f[0] > 2 * f[-1]


def test_crowd_size_does_not_change_the_pairs_and_subsample_relabels_them(toy) -> None:
    big = simulate_pool(toy, crowd_config("mixed", seed=6, n_annotators=100), 400, 30)
    small = simulate_pool(toy, crowd_config("mixed", seed=6, n_annotators=10), 400, 30)
    np.testing.assert_array_equal(big.start0, small.start0)
    np.testing.assert_array_equal(big.start1, small.start1)
    sub = subsample(big, toy, 10)
    assert set(np.unique(sub.annotator)) == set(range(10))
    np.testing.assert_array_equal(np.sort(sub.start0 * 10**6 + sub.start1), np.sort(big.start0 * 10**6 + big.start1))
    # the same crowd of 10 on the same pairs: relabeling equals simulating it directly
    np.testing.assert_array_equal(sub.label[np.argsort(sub.pair_id)], small.label[np.argsort(small.pair_id)])


def test_assignment_is_balanced_and_redundant_labels_come_from_distinct_annotators(toy) -> None:
    for assignment in ("random", "by-content"):
        pool = simulate_pool(toy, crowd_config("mixed", seed=7, n_annotators=30, redundancy=3,
                                               assignment=assignment), 401, 30)
        counts = np.bincount(pool.annotator, minlength=30)
        assert counts.max() - counts.min() <= 1 and counts.sum() == 3 * 401
        for pid in np.unique(pool.pair_id):
            assert np.unique(pool.annotator[pool.pair_id == pid]).size == 3
        for a in range(30):  # query order: a per-annotator counter
            q = np.sort(pool.query_order[pool.annotator == a])
            np.testing.assert_array_equal(q, np.arange(q.size))


def test_by_content_assignment_makes_the_type_predictable_from_the_data_labeled(toy) -> None:
    def type_return_spread(assignment: str) -> float:
        pool = simulate_pool(toy, crowd_config("types", seed=8, n_annotators=40, assignment=assignment), 800, 30)
        ret = segment_returns(toy, pool.start0, 30) + segment_returns(toy, pool.start1, 30)
        means = [ret[pool.annotator_type == t].mean() for t in np.unique(pool.annotator_type)]
        return float(np.std(means) / np.std(ret))

    assert type_return_spread("by-content") > 0.3 > type_return_spread("random")


def test_by_feature_assignment_switches_the_type_at_a_threshold_of_the_pairs_first_observation(toy) -> None:
    pool = simulate_pool(toy, crowd_config("switch", seed=9, n_annotators=40, assignment="by-feature"), 600, 30)
    idx = np.concatenate([pool.start0, pool.start1])[:, None] + np.arange(30)
    feature = toy.observations[idx, 0].mean(axis=1).reshape(2, -1).mean(axis=0)  # (L,) the pair's mean obs[0]
    assert sorted(np.unique(pool.annotator_type)) == [0, 1]
    low, high = feature[pool.annotator_type == 0], feature[pool.annotator_type == 1]
    assert low.max() <= high.min()  # one threshold splits the types
    shuffled = simulate_pool(toy, crowd_config("switch", seed=9, n_annotators=40, assignment="random"), 600, 30)
    feature_r = toy.observations[np.concatenate([shuffled.start0, shuffled.start1])[:, None] + np.arange(30), 0]
    feature_r = feature_r.mean(axis=1).reshape(2, -1).mean(axis=0)
    assert feature_r[shuffled.annotator_type == 0].max() > feature_r[shuffled.annotator_type == 1].min()


def test_simulation_is_deterministic(toy) -> None:
    a = simulate_pool(toy, crowd_config("mixed", seed=9), 300, 30)
    b = simulate_pool(toy, crowd_config("mixed", seed=9), 300, 30)
    for name in ("start0", "start1", "label", "annotator", "query_order", "p_second", "annotator_type"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.metadata == b.metadata
    c = simulate_pool(toy, crowd_config("mixed", seed=10), 300, 30)
    assert not np.array_equal(a.start0, c.start0)


def test_pool_records_ground_truth_and_dataset_identity(toy) -> None:
    pool = simulate_pool(toy, crowd_config("mixed", seed=11), 200, 30, preset="mixed")
    pool.validate(toy)
    assert not pool.corrupted.any()
    assert pool.metadata["dataset_fingerprint"] == toy.fingerprint()
    assert pool.metadata["crowd"]["preset"] == "mixed" and pool.metadata["crowd"]["seed"] == 11
    assert np.isfinite(pool.p_second).all() and np.isin(pool.gt_label, (0.0, 0.5, 1.0)).all()


def test_careless_labels_have_probability_one_half_and_adversarial_ones_are_reversed(toy) -> None:
    pool = simulate_pool(toy, crowd_config("oracle", seed=12, careless=0.3, adversarial=0.3), 1500, 30)
    annotators = build_annotators(crowd_config("oracle", seed=12, careless=0.3, adversarial=0.3), 6)
    kind = np.array([annotators[a].kind for a in pool.annotator])
    assert np.all(pool.p_second[kind == CARELESS] == 0.5)
    both = (pool.label != 0.5) & (pool.gt_label != 0.5)
    adv = both & (kind == ADVERSARIAL)
    assert adv.sum() > 100 and np.mean(pool.label[adv] == pool.gt_label[adv]) < 0.02
    np.testing.assert_array_equal(pool.p_second[adv], 1.0 - pool.gt_label[adv])


def test_mistakes_mix_the_label_probability(toy) -> None:
    pool = simulate_pool(toy, crowd_config("mistake", seed=13), 2000, 30)
    both = (pool.label != 0.5) & (pool.gt_label != 0.5)
    np.testing.assert_allclose(np.sort(np.unique(pool.p_second[both])), [0.1, 0.9], atol=1e-6)
    assert abs(_agreement(pool) - 0.9) < 0.03


def test_myopic_preset_disagrees_only_through_myopia(toy) -> None:
    src = disagreement_sources(simulate_pool(toy, crowd_config("myopic", seed=14), 2000, 50))
    assert src["n_disagreements"] > 0 and src["shares"]["myopia"] == 1.0


def test_skip_preset_drops_about_the_skip_rate_of_queries(toy) -> None:
    pool = simulate_pool(toy, crowd_config("skip", seed=15), 2000, 30)
    assert 0.04 < 1 - pool.n_labels / 2000 < 0.16
    assert pool.metadata["crowd_truth"]["n_skipped"] == 2000 - pool.n_labels


def test_drift_makes_the_same_pair_asked_twice_get_different_answers(toy) -> None:
    starts = toy.segment_starts(30)
    rng = np.random.default_rng(0)
    s0, s1 = rng.choice(starts, 100), rng.choice(starts, 100)
    twice0, twice1 = np.concatenate([s0, s0]), np.concatenate([s1, s1])  # every pair asked twice
    config = crowd_config("types-drift", seed=16, n_annotators=1)
    pool = label_pairs(toy, twice0, twice1, 30, config)
    order = np.argsort(pool.pair_id)
    first, second = pool.label[order][:100], pool.label[order][100:]
    assert 0 < np.sum(first != second) < 60
    steady = label_pairs(toy, twice0, twice1, 30, crowd_config("types", seed=16, n_annotators=1))
    order = np.argsort(steady.pair_id)
    assert np.sum(steady.label[order][:100] != steady.label[order][100:]) < np.sum(first != second)


def test_flip_rate_lowers_agreement_by_rate_times_two_agreement_minus_one(toy) -> None:
    pool = simulate_pool(toy, crowd_config("mixed", seed=17), 4000, 30)
    a = _agreement(pool)
    flipped = flip_labels(pool, 0.2, seed=17)
    assert _agreement(flipped) == pytest.approx(a - 0.2 * (2 * a - 1), abs=0.025)
    after = disagreement_sources(flipped)["after_corruption"]
    assert 0 < after["corrupted"] < after["n_disagreements"]


@requires_shared_data
def test_mixed_crowd_is_calibrated_on_shared_hopper_medium_replay() -> None:
    ds = load_hdf5(SHARED_DATA / "hopper-medium-replay.hdf5")
    stats = pool_stats(simulate_pool(ds, crowd_config("mixed", seed=3), 2000, 50))
    assert 0.02 <= stats["tie_rate"] <= 0.15
    assert 0.65 <= stats["gt_agreement"] <= 0.78
    assert 0.45 <= stats["position_bias"] <= 0.55
    oracle = simulate_pool(ds, crowd_config("oracle", seed=3), 1000, 50)
    assert _agreement(oracle) >= 0.99


def test_antmaze_crowd_ties_more_and_the_oracle_ties_exactly_with_the_teacher() -> None:
    maze = make_antmaze_dataset()
    oracle = simulate_pool(maze, crowd_config("oracle", seed=18), 1000, 50)
    np.testing.assert_array_equal(oracle.label == 0.5, oracle.gt_label == 0.5)  # sparse reward: equal returns
    assert _agreement(oracle) == 1.0
    mixed = pool_stats(simulate_pool(maze, crowd_config("mixed", seed=18), 2000, 50))
    assert 0.13 <= mixed["tie_rate"] <= 0.25


def test_type_agreement_tells_which_latent_types_the_labels_can_separate(toy) -> None:
    pool = simulate_pool(toy, crowd_config("types", seed=2, redundancy=3), 400, 40)
    agreement = type_agreement(pool, toy)
    assert agreement.shape == (6, 6) and np.allclose(agreement, agreement.T) and np.allclose(np.diag(agreement), 1)
    assert agreement.min() < 0.9  # strong styles: some types disagree on many pairs
    no_style = simulate_pool(toy, crowd_config("types", seed=2, style_strength=0.0), 400, 40)
    assert np.allclose(type_agreement(no_style, toy), 1.0)  # every type values the task alone: one group
    assert identifiable_groups(type_agreement(no_style, toy)).tolist() == [0] * 6
    with pytest.raises(PrefMoEError, match="not a simulated pool"):
        type_agreement(dataclasses.replace(pool, metadata={}), toy)


def test_identifiable_groups_join_types_that_agree_transitively() -> None:
    a = np.eye(5)
    a[0, 3] = a[3, 0] = 0.99
    a[3, 4] = a[4, 3] = 0.985  # 0 ~ 3 ~ 4 (0 and 4 alone agree less: still one group)
    a[1, 2] = a[2, 1] = 0.9
    assert identifiable_groups(a).tolist() == [0, 1, 2, 0, 0]
    assert identifiable_groups(a, threshold=0.9).tolist() == [0, 1, 1, 0, 0]
