"""Import Uni-RLHF (Clean-Offline-RLHF) label files into a PreferencePool.

A label set is three pickled numpy arrays sharing one suffix S: `indices_1_S.pkl`, `indices_2_S.pkl` (start
index of segment 1 and 2, in D4RL's qlearning order) and one label file `<prefix>_S.pkl`, e.g.
`human_label_domain_mujoco_env_hopper-medium-replay-v2_num_2000_len_200_<uuid>.pkl`. A crowd label file holds
(N,) labels 0 (segment 1 preferred), 1 (segment 2) or -1 (equal); a scripted-teacher file holds (N, 2) soft labels
([1, 0] = segment 1, [0.5, 0.5] = tie). The teacher's rows come in another order, so the two are joined on the
index pair (idx1, idx2), never by row. Every pickle is read through `SafeUnpickler`, which runs nothing.

The indices only make sense on the dataset they were drawn from, so the environment a file name (`env_<E>_num_`)
or the label folder's name gives (a task name such as `walker2d-medium-replay-v2`) must be the dataset's.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prefmoe.data.qlearning import full_from_qlearning, qlearning_indices
from prefmoe.envs.tasks import TASKS, TaskSpec, get_task
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import PreferencePool, dataset_metadata
from prefmoe.prefs.safe_pickle import load_array

if TYPE_CHECKING:
    from prefmoe.data.dataset import OfflineDataset

_LEN_RE = re.compile(r"(?:^|_)len_(\d+)(?:_|$)")
_ENV_RE = re.compile(r"(?:^|_)env_(.+?)_num_")
_VERSION_RE = re.compile(r"-v\d+$")
ON_CROSSING = ("drop", "error")


@dataclass(frozen=True)
class LabelFileSet:
    """The three files of one label set."""

    indices_1: Path
    indices_2: Path
    labels: Path

    @property
    def suffix(self) -> str:
        return self.indices_1.stem.removeprefix("indices_1_")

    @property
    def segment_len(self) -> int | None:
        """The `len_<L>` in the file name, if any."""
        match = _LEN_RE.search(self.suffix)
        return int(match.group(1)) if match else None

    @property
    def env(self) -> str | None:
        """The `env_<E>_num_` in the file name, if any (e.g. `hopper-medium-replay-v2`)."""
        match = _ENV_RE.search(self.suffix)
        return match.group(1) if match else None


def find_label_sets(folder: str | os.PathLike[str], match: str | None = None) -> list[LabelFileSet]:
    """Every complete label set under `folder` (recursively) whose file names contain `match`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PrefMoEError(f"{folder}: no such folder")
    sets = []
    for parent in sorted({p.parent for p in folder.rglob("indices_1_*.pkl")}):
        firsts = sorted(parent.glob("indices_1_*.pkl"))
        suffixes = [p.stem.removeprefix("indices_1_") for p in firsts]
        # A label file `<prefix>_S.pkl` belongs to the longest suffix S it ends with (suffixes can nest).
        owner: dict[str, list[Path]] = {sfx: [] for sfx in suffixes}
        for p in sorted(parent.glob("*.pkl")):
            if p.name.startswith(("indices_1_", "indices_2_")):
                continue
            ends = [sfx for sfx in suffixes if p.stem.endswith(f"_{sfx}")]
            if ends:
                owner[max(ends, key=len)].append(p)
        for first, suffix in zip(firsts, suffixes, strict=True):
            if match is not None and match not in suffix:
                continue
            second = first.with_name(f"indices_2_{suffix}.pkl")
            if not second.is_file():
                raise PrefMoEError(f"{first}: no matching {second.name} next to it")
            labels = owner[suffix]
            if not labels:
                raise PrefMoEError(f"{first}: no label file *_{suffix}.pkl next to it")
            if len(labels) > 1:
                raise PrefMoEError(f"{first}: several label files share its suffix: "
                                   f"{', '.join(p.name for p in labels)}")
            sets.append(LabelFileSet(first, second, labels[0]))
    return sets


def read_label_set(files: LabelFileSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(idx1, idx2, labels) as stored: (N,) int64 qlearning starts and the raw (N,) or (N, 2) labels."""
    idx = []
    for path in (files.indices_1, files.indices_2):
        arr = load_array(path)
        if arr.ndim == 2 and arr.shape[1] == 1:
            arr = arr[:, 0]
        if arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.integer) or _integral(arr)):
            raise PrefMoEError(f"{path}: expected (N,) integer start indices, got {arr.dtype} {arr.shape}")
        if arr.dtype.kind in "uf":  # an unsigned or float index that int64 cannot hold
            beyond = np.flatnonzero(np.abs(arr.astype(np.float64)) >= 2.0**63)
            if beyond.size:
                raise PrefMoEError(f"{path}: start index {beyond[0]} is {arr[beyond[0]].item()!r}, beyond the rows "
                                   "of any dataset")
        idx.append(arr.astype(np.int64))
    labels = load_array(files.labels)
    if labels.ndim == 2 and labels.shape[1] == 1:
        labels = labels[:, 0]
    if labels.ndim not in (1, 2) or labels.ndim == 2 and labels.shape[1] != 2:
        raise PrefMoEError(f"{files.labels}: expected (N,) crowd or (N, 2) scripted-teacher labels, got shape "
                           f"{labels.shape}")
    n = idx[0].shape[0]
    if idx[1].shape[0] != n or labels.shape[0] != n:
        raise PrefMoEError(
            f"{files.labels}: {labels.shape[0]} labels, but {n} and {idx[1].shape[0]} start indices in "
            f"{files.indices_1.name} / {files.indices_2.name}"
        )
    return idx[0], idx[1], labels


def crowd_labels(raw: np.ndarray, path: Path) -> np.ndarray:
    """(N,) 0 / 1 / -1 crowd labels as pool labels 0 / 1 / 0.5."""
    if raw.ndim != 1:
        raise PrefMoEError(f"{path}: crowd labels must be (N,) values 0, 1 or -1, got shape {raw.shape}")
    bad = ~np.isin(raw, (0, 1, -1))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise PrefMoEError(f"{path}: label {i} is {raw[i]!r}; crowd labels must be 0, 1 or -1 (equal)")
    return np.where(raw == -1, 0.5, raw).astype(np.float32)


def teacher_labels(raw: np.ndarray, path: Path) -> np.ndarray:
    """(N, 2) soft labels as pool labels: P[second segment] in {0, 0.5, 1}."""
    if raw.ndim != 2 or raw.shape[1] != 2:
        raise PrefMoEError(f"{path}: scripted-teacher labels must be (N, 2) soft labels, got shape {raw.shape}")
    second = raw[:, 1].astype(np.float64)
    ok = np.isclose(raw.sum(axis=1), 1.0) & np.isin(second, (0.0, 0.5, 1.0))
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise PrefMoEError(f"{path}: row {i} is {raw[i].tolist()}; expected [1, 0], [0, 1] or [0.5, 0.5]")
    return second.astype(np.float32)


def import_unirlhf(folder: str | os.PathLike[str], dataset: OfflineDataset, segment_len: int | None = None,
                   teacher_dir: str | os.PathLike[str] | None = None, match: str | None = None,
                   on_crossing: str = "drop", check_env: bool = True) -> PreferencePool:
    """A pool of the crowd labels in `folder` on `dataset`, with the scripted teacher's labels as `gt_label`.

    `folder` holds one crowd label set (or several, with `match` choosing one) and optionally the teacher's set;
    `teacher_dir` is another folder to look for the teacher's. Segments whose qlearning rows span a dropped
    timeout step cross an episode end in the full order: `on_crossing="drop"` drops those pairs (counted in
    metadata["provenance"]), "error" refuses the file. An environment named by a file or folder name that is not
    the dataset's is refused unless `check_env` is False.
    """
    if on_crossing not in ON_CROSSING:
        raise PrefMoEError(f"on_crossing must be one of {', '.join(ON_CROSSING)}, got {on_crossing!r}")
    sets = find_label_sets(folder, match)
    if teacher_dir is not None:
        sets += [s for s in find_label_sets(teacher_dir, match) if s not in sets]
    if not sets:
        hint = f" matching {match!r}" if match else ""
        raise PrefMoEError(f"{folder}: no Uni-RLHF label set{hint} (indices_1_*.pkl, indices_2_*.pkl, *_label_*.pkl)")
    if check_env:
        for s in sets:
            check_environment(s, dataset)
    loaded = [(s, *read_label_set(s)) for s in sets]
    crowd = [x for x in loaded if x[3].ndim == 1]
    teacher = [x for x in loaded if x[3].ndim == 2]
    if len(crowd) != 1:
        names = ", ".join(x[0].labels.name for x in crowd) or "none"
        raise PrefMoEError(f"{folder}: expected one crowd label file, found {len(crowd)} ({names}); "
                           "pick one with --match")
    if len(teacher) > 1:
        raise PrefMoEError(f"{folder}: several scripted-teacher label files "
                           f"({', '.join(x[0].labels.name for x in teacher)}); pick one with --match")
    files, q0, q1, raw = crowd[0]
    label = crowd_labels(raw, files.labels)
    length = _segment_len(segment_len, files)

    gt = None
    n_without_teacher = 0
    if teacher:
        t_files, t0, t1, t_raw = teacher[0]
        gt, n_without_teacher = _join_teacher(q0, q1, t0, t1, teacher_labels(t_raw, t_files.labels))

    keep = np.ones(label.size, bool)
    if on_crossing == "drop":
        keep = _inside_episodes(dataset, q0, length, files.indices_1) & _inside_episodes(dataset, q1, length,
                                                                                        files.indices_2)
        if not keep.any():
            raise PrefMoEError(f"{files.labels}: every pair crosses an episode end of {dataset.source} with "
                               f"segment length {length}; is this the right dataset and length?")
    start0 = full_from_qlearning(dataset, q0[keep], length, what=f"{files.indices_1.name}: segment")
    start1 = full_from_qlearning(dataset, q1[keep], length, what=f"{files.indices_2.name}: segment")
    provenance: dict[str, Any] = {
        "format": "uni-rlhf", "crowd_files": [str(p) for p in (files.indices_1, files.indices_2, files.labels)],
        "teacher_files": [str(p) for p in (teacher[0][0].indices_1, teacher[0][0].indices_2,
                                           teacher[0][0].labels)] if teacher else [],
        "n_in_file": int(label.size), "n_dropped_crossing": int((~keep).sum()),
        "n_without_teacher": int(n_without_teacher), "index_order": "d4rl-qlearning",
        "env_checked": check_env,
    }
    pool = PreferencePool(
        start0=start0, start1=start1, label=label[keep], segment_len=length,
        annotator=np.full(int(keep.sum()), -1, dtype=np.int64),
        pair_id=np.arange(int(keep.sum()), dtype=np.int64),
        gt_label=None if gt is None else gt[keep],
        metadata={**dataset_metadata(dataset), "crowd": None, "provenance": provenance},
        source=str(files.labels),
    )
    pool.validate(dataset)
    return pool


def check_environment(files: LabelFileSet, dataset: OfflineDataset) -> None:
    """Raise PrefMoEError when the label file's name (`env_<E>_num_`) or its folder's name (a task name) names
    another environment than `dataset`'s; names that say nothing, or a dataset that does not say, pass."""
    claims = [(files.labels.name, files.env)] if files.env else []
    folder_task = _task_in(files.labels.parent.name)
    if folder_task is not None:
        claims.append((f"folder {files.labels.parent.name}", folder_task.name))
    for where, env in claims:
        if not _same_environment(env, dataset):
            ours = dataset.metadata.get("task") or dataset.env_id or "?"
            raise PrefMoEError(f"{where}: labels for {env}, but {dataset.source} is {ours}; import them onto "
                               "their own dataset (--allow-env-mismatch imports anyway)")


def _same_environment(env: str, dataset: OfflineDataset) -> bool:
    claimed = _task(env)
    ours = _task(str(dataset.metadata.get("task") or ""))
    if claimed is not None and ours is not None:
        return claimed.name == ours.name
    if claimed is not None and dataset.env_id:
        return claimed.env_id.lower() == dataset.env_id.lower()
    if dataset.env_id:  # an environment the registry does not know: compare the families (toy-v0 ~ Toy-v0)
        return _family(env) == _family(dataset.env_id) or (ours is not None and _family(env) == _family(ours.name))
    return True


def _task(name: str) -> TaskSpec | None:
    for candidate in (name, _VERSION_RE.sub("", name)):
        try:
            return get_task(candidate) if candidate else None
        except PrefMoEError:
            continue
    return None


def _task_in(folder_name: str) -> TaskSpec | None:
    """The registered task whose name appears in a folder's name (the longest, so hopper-medium-replay beats
    hopper-medium), if any."""
    text = folder_name.lower()
    found = [t for t in TASKS.values() if re.search(rf"(?:^|[^a-z0-9-]){re.escape(t.name)}(?:-v\d+)?(?:$|[^a-z0-9-])",
                                                    text)]
    return max(found, key=lambda t: len(t.name)) if found else None


def _family(env: str) -> str:
    """hopper of hopper-medium-replay-v2, Hopper-v5 or hopper_medium; toy of Toy-v0."""
    return re.split(r"[-_]", env.strip().lower(), maxsplit=1)[0]


def _segment_len(option: int | None, files: LabelFileSet) -> int:
    from_name = files.segment_len
    if option is None:
        if from_name is None:
            raise PrefMoEError(f"{files.labels}: no len_<L> in the file name; give the segment length")
        return from_name
    if option < 1:
        raise PrefMoEError(f"segment length must be positive, got {option}")
    return int(option)


def _join_teacher(q0: np.ndarray, q1: np.ndarray, t0: np.ndarray, t1: np.ndarray, t_label: np.ndarray
                  ) -> tuple[np.ndarray, int]:
    """(gt, n_missing): the teacher's label of each crowd pair, matched on (idx1, idx2); NaN where absent.

    A teacher row stored as (idx2, idx1) counts too, with its label mirrored.
    """
    table: dict[tuple[int, int], float] = {}
    for a, b, y in zip(t0.tolist(), t1.tolist(), t_label.tolist(), strict=True):
        table.setdefault((a, b), y)
    for a, b, y in zip(t0.tolist(), t1.tolist(), t_label.tolist(), strict=True):
        table.setdefault((b, a), 1.0 - y)
    gt = np.array([table.get((a, b), np.nan) for a, b in zip(q0.tolist(), q1.tolist(), strict=True)],
                  dtype=np.float32)
    return gt, int(np.isnan(gt).sum())


def _inside_episodes(dataset: OfflineDataset, q: np.ndarray, length: int, path: Path) -> np.ndarray:
    """(N,) whether each qlearning segment maps onto consecutive full-order rows (no dropped timeout inside)."""
    idx = qlearning_indices(dataset)
    outside = (q < 0) | (q > idx.size - length)  # not q + length - 1 >= size: that sum wraps near 2^63
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise PrefMoEError(
            f"{path}: segment {i} starts at qlearning index {int(q[i])} with length {length}, outside "
            f"{dataset.source}'s qlearning view of {idx.size} rows; is this the right dataset?"
        )
    return idx[q + length - 1] - idx[q] == length - 1


def _integral(arr: np.ndarray) -> bool:
    return np.issubdtype(arr.dtype, np.floating) and bool(np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)))
