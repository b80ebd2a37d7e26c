"""PreferencePool: labeled pairs of segments of one offline dataset, with annotator identity.

One row per label (a pair may be labeled several times, by different annotators or by the same one twice).
Indices address the dataset's full transition order. `save` / `load` read and write the pool file through
`pool_file.py` (its format and the arrays' dtypes).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prefmoe.errors import OutputsStale, PrefMoEError
from prefmoe.prefs.pool_file import OPTIONAL_ARRAYS, read_pool_file, write_pool_file

if TYPE_CHECKING:
    from prefmoe.data.dataset import OfflineDataset

FIRST = 0.0  # the first segment is preferred
SECOND = 1.0  # the second segment is preferred
TIE = 0.5
LABEL_VALUES = (FIRST, TIE, SECOND)
# Longer than any episode of the paper's datasets (D4RL 1000 steps, MetaWorld 500) ten times over: a longer segment
# is a corrupt or mistyped value, whose windows would not even fit in memory.
MAX_SEGMENT_LEN = 10_000


@dataclass
class PreferencePool:
    start0: np.ndarray  # (M,) int64 start of segment 0 in the full order
    start1: np.ndarray  # (M,) int64 start of segment 1
    label: np.ndarray  # (M,) float32 in {0, 0.5, 1}: 0 = first preferred, 1 = second, 0.5 = tie
    segment_len: int
    annotator: np.ndarray | None = None  # (M,) int64, -1 = unknown
    query_order: np.ndarray | None = None  # (M,) int64, a per-annotator counter
    pair_id: np.ndarray | None = None  # (M,) int64, equal for labels of the same pair
    # optional ground truth (simulated crowds):
    gt_label: np.ndarray | None = None  # (M,) float32 task-reward teacher's label, NaN unknown
    annotator_type: np.ndarray | None = None  # (M,) int64 latent type, -1 unknown
    corrupted: np.ndarray | None = None  # (M,) bool: label was flipped by corruption
    p_second: np.ndarray | None = None  # (M,) float32 simulator's P[label = second | pair], NaN unknown
    metadata: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def n_labels(self) -> int:
        return int(self.label.shape[0])

    def __len__(self) -> int:
        return self.n_labels

    def __repr__(self) -> str:
        """Sizes and source (the dataclass repr would print every array)."""
        annotators = int(np.unique(self.annotators()[self.annotators() >= 0]).size)
        truth = ", with ground truth" if self.has_ground_truth else ""
        return (f"PreferencePool({self.source}: {self.n_labels:,} labels of {self.n_pairs:,} pairs, segment_len "
                f"{self.segment_len}, {annotators} annotators, tie rate {float(np.mean(self.label == TIE)):.3f}"
                f"{truth})")

    # ----------------------------------------------------------------- validation
    def validate(self, dataset: OfflineDataset | None = None) -> None:
        """Raise PrefMoEError unless arrays agree, labels are in {0, 0.5, 1}, segments start at 0 or later and end
        inside the dataset size the pool records, and, given `dataset`, the pool indexes it: same fingerprint when
        one is recorded, segments inside the dataset and inside one episode."""
        where = self.source
        if (isinstance(self.segment_len, bool) or not isinstance(self.segment_len, int | np.integer)
                or not 1 <= int(self.segment_len) <= MAX_SEGMENT_LEN):
            raise PrefMoEError(f"{where}: segment_len must be an integer from 1 to {MAX_SEGMENT_LEN}, got "
                               f"{self.segment_len!r}")
        m = None
        for name in ("start0", "start1", "label", *OPTIONAL_ARRAYS):
            arr = getattr(self, name)
            if arr is None:
                if name in ("start0", "start1", "label"):
                    raise PrefMoEError(f"{where}: the pool has no '{name}' array")
                continue
            arr = np.asarray(arr)
            if arr.ndim != 1:
                raise PrefMoEError(f"{where}: array '{name}' must be 1-D (one row per label), got shape {arr.shape}")
            if m is None:
                m = arr.shape[0]
            elif arr.shape[0] != m:
                raise PrefMoEError(f"{where}: array '{name}' has {arr.shape[0]} rows, 'start0' has {m}")
            if name in ("start0", "start1", "annotator", "query_order", "pair_id", "annotator_type") and not (
                    np.issubdtype(arr.dtype, np.integer)):
                raise PrefMoEError(f"{where}: array '{name}' must hold integers, got dtype {arr.dtype}")
        bad = ~np.isin(self.label, LABEL_VALUES)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise PrefMoEError(
                f"{where}: label {i} is {self.label[i]!r}; labels must be 0 (first preferred), 1 (second) or 0.5 (tie)"
                f" ({int(bad.sum())} bad labels)"
            )
        if self.gt_label is not None:
            gt = np.asarray(self.gt_label, dtype=np.float64)
            bad = ~(np.isin(gt, LABEL_VALUES) | np.isnan(gt))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise PrefMoEError(f"{where}: gt_label {i} is {gt[i]!r}; must be 0, 0.5, 1 or NaN (unknown)")
        if self.p_second is not None:
            p = np.asarray(self.p_second, dtype=np.float64)
            bad = ~(((p >= 0) & (p <= 1)) | np.isnan(p))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise PrefMoEError(f"{where}: p_second {i} is {p[i]!r}; must be a probability in [0, 1] or NaN")
        if dataset is not None:
            self.check_dataset(dataset)  # checks the segments against the dataset itself
        else:
            self._check_starts()

    def _check_starts(self) -> None:
        """Segments start at 0 or later and, where the pool records its dataset's size, end inside it."""
        size = self.metadata.get("dataset_transitions")
        known = isinstance(size, int) and not isinstance(size, bool)
        for name in ("start0", "start1"):
            starts = np.asarray(getattr(self, name))
            if starts.size == 0:
                continue
            low = int(np.argmin(starts))
            if starts[low] < 0:
                raise PrefMoEError(f"{self.source}: {name} of label {low} is {int(starts[low])}; segment starts "
                                   "must be 0 or more")
            high = int(np.argmax(starts))
            if known and int(starts[high]) + int(self.segment_len) > size:
                raise PrefMoEError(
                    f"{self.source}: {name} of label {high} is {int(starts[high])}, so its {int(self.segment_len)}-"
                    f"step segment ends past the {size} transitions of the dataset the pool was built for"
                )

    def check_dataset(self, dataset: OfflineDataset) -> None:
        """Raise unless this pool was built for `dataset` (fingerprint) and its segments lie inside its episodes."""
        recorded = self.metadata.get("dataset_fingerprint")
        actual = dataset.fingerprint()
        if recorded is not None and recorded != actual:
            built_for = self.metadata.get("dataset_source") or self.metadata.get("env_id") or "?"
            raise OutputsStale(
                f"pool {self.source} was built for dataset {built_for} (fingerprint {recorded}), "
                f"not {dataset.source} ({actual})"
            )
        length = int(self.segment_len)
        dataset.check_segments(self.start0, length, what=f"pool {self.source}: segment 0 of label")
        dataset.check_segments(self.start1, length, what=f"pool {self.source}: segment 1 of label")

    # ----------------------------------------------------------------- pairs and labels
    @property
    def has_ground_truth(self) -> bool:
        """Whether any label has a known task-reward teacher label."""
        return self.gt_label is not None and bool(np.isfinite(self.gt_label).any())

    def pair_ids(self) -> np.ndarray:
        """(M,) the pair each label belongs to: `pair_id` when set, else one id per distinct (start0, start1)."""
        if self.pair_id is not None:
            return np.asarray(self.pair_id, dtype=np.int64)
        _, inverse = np.unique(np.stack([self.start0, self.start1], axis=1), axis=0, return_inverse=True)
        return inverse.reshape(-1).astype(np.int64)

    def pairs(self) -> np.ndarray:
        """(P,) the distinct pair ids, sorted."""
        return np.unique(self.pair_ids())

    @property
    def n_pairs(self) -> int:
        return int(self.pairs().size)

    def non_tie_mask(self) -> np.ndarray:
        """(M,) bool: the label prefers one segment."""
        return self.label != TIE

    def select(self, rows: np.ndarray) -> PreferencePool:
        """The labels at `rows` (a bool mask of length M, or integer indices), as a new pool."""
        rows = np.asarray(rows)
        if rows.dtype == np.bool_:
            if rows.shape != (self.n_labels,):
                raise PrefMoEError(f"{self.source}: a selection mask needs {self.n_labels} entries, got {rows.shape}")
            rows = np.flatnonzero(rows)
        rows = rows.astype(np.int64)
        if rows.size and (rows.min() < -self.n_labels or rows.max() >= self.n_labels):
            raise PrefMoEError(f"{self.source}: selected row outside the pool's {self.n_labels} labels")
        changes = {name: getattr(self, name)[rows] for name in ("start0", "start1", "label", *OPTIONAL_ARRAYS)
                   if getattr(self, name) is not None}
        if self.pair_id is None:
            changes["pair_id"] = self.pair_ids()[rows]  # keep pair identity stable across selections
        return dataclasses.replace(self, **changes, metadata=dict(self.metadata))

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple[PreferencePool, PreferencePool]:
        """(train, val) by pair: every label of a pair lands on the same side; seeded."""
        if not 0.0 <= val_fraction < 1.0:
            raise PrefMoEError(f"val_fraction must be in [0, 1), got {val_fraction}")
        ids = self.pair_ids()
        pairs = np.unique(ids)
        n_val = int(round(val_fraction * pairs.size))
        if val_fraction > 0 and pairs.size >= 2:
            n_val = min(max(n_val, 1), pairs.size - 1)
        rng = np.random.default_rng(seed)
        val_pairs = rng.permutation(pairs)[:n_val]
        in_val = np.isin(ids, val_pairs)
        return self.select(~in_val), self.select(in_val)

    def with_labels(self, new_label: np.ndarray, **changes: Any) -> PreferencePool:
        """A copy with new labels (and any other field replaced), validated."""
        new_label = np.asarray(new_label, dtype=np.float32)
        meta = dict(changes.pop("metadata", self.metadata))
        pool = dataclasses.replace(self, label=new_label, metadata=meta, **changes)
        pool.validate()
        return pool

    def annotators(self) -> np.ndarray:
        """(M,) annotator ids, -1 where unknown."""
        if self.annotator is None:
            return np.full(self.n_labels, -1, dtype=np.int64)
        return np.asarray(self.annotator, dtype=np.int64)

    # ----------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Validate the pool and write it atomically to `path` (a complete file or none)."""
        self.validate()
        arrays = {name: getattr(self, name) for name in ("start0", "start1", "label", *OPTIONAL_ARRAYS)}
        return write_pool_file(path, arrays, self.segment_len, self.metadata)

    @classmethod
    def load(cls, path: str | os.PathLike[str], dataset: OfflineDataset | None = None) -> PreferencePool:
        """Read a pool file; with `dataset`, also check the pool was built for it. Every problem is a PrefMoEError."""
        pool = cls(**read_pool_file(path), source=str(Path(path)))
        pool.validate(dataset)
        return pool


def dataset_metadata(dataset: OfflineDataset) -> dict[str, Any]:
    """The pool metadata that ties a pool to `dataset`: fingerprint (checked on load), source, env id, task."""
    return {
        "dataset_fingerprint": dataset.fingerprint(),
        "dataset_source": dataset.source,
        "env_id": dataset.env_id,
        "task": dataset.metadata.get("task"),
        "dataset_transitions": dataset.n_transitions,
    }
