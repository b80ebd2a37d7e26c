"""Uni-RLHF label files the tests write themselves (pickled numpy arrays, as the released files are)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from prefmoe.data.qlearning import qlearning_indices

SUFFIX = "domain_mujoco_env_toy-v0_num_{n}_len_{L}_0a1b2c"


def dump_pickle(path: Path, arr) -> None:
    path.write_bytes(pickle.dumps(arr))


def write_unirlhf(folder: Path, dataset, n: int = 30, segment_len: int = 8, seed: int = 0, teacher: bool = True
                  ) -> dict[str, np.ndarray]:
    """A crowd label set (and a teacher set in shuffled row order) whose pairs lie inside episodes."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    idx = qlearning_indices(dataset)
    full = dataset.segment_starts(segment_len)
    # qlearning starts of segments that skip no dropped step, i.e. stay inside one episode
    q_all = np.searchsorted(idx, full)
    ok = (q_all + segment_len - 1 < idx.size) & (idx[q_all] == full)
    ok &= idx[np.minimum(q_all + segment_len - 1, idx.size - 1)] - full == segment_len - 1
    q_valid = q_all[ok]
    q1 = rng.choice(q_valid, n)
    q2 = rng.choice(q_valid, n)
    human = rng.choice([0, 1, -1], n)
    suffix = SUFFIX.format(n=n, L=segment_len)
    dump_pickle(folder / f"indices_1_{suffix}.pkl", q1)
    dump_pickle(folder / f"indices_2_{suffix}.pkl", q2)
    dump_pickle(folder / f"human_label_{suffix}.pkl", human)
    gt = rng.choice([0.0, 0.5, 1.0], n)
    if teacher:
        perm = rng.permutation(n)
        soft = np.stack([1 - gt, gt], axis=1)[perm]
        tsuffix = "scripted_" + suffix
        dump_pickle(folder / f"indices_1_{tsuffix}.pkl", q1[perm])
        dump_pickle(folder / f"indices_2_{tsuffix}.pkl", q2[perm])
        dump_pickle(folder / f"fake_label_{tsuffix}.pkl", soft)
    return {"q1": q1, "q2": q2, "human": human, "gt": gt, "idx": idx}
