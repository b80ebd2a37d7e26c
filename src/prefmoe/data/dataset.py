"""OfflineDataset: transitions in the dataset's full order, with episode boundaries and segments."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prefmoe.errors import PrefMoEError

FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


@dataclass
class OfflineDataset:
    """Transitions of an offline dataset in D4RL's key layout.

    An episode ends at a transition whose `timeouts` flag (time limit, or the end of the collected data) is set,
    or whose `terminals` flag (true termination: a learner does not bootstrap past it) is set and after which the
    trajectory does not run on, i.e. the next row's observation is not this row's next observation; the last
    transition always ends an episode. D4RL's AntMaze files set terminals on every step near the goal while the
    ant walks on, so those terminals stop bootstrapping without splitting the episode. `infos` holds per-transition
    extras (`infos/success`, `infos/goal`, `infos/x_position`, ...), `metadata` JSON-serializable attributes
    (env id, recipe, ...), and `source` the file it came from, for error messages.
    """

    observations: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, act_dim) float32
    rewards: np.ndarray  # (N,) float32
    next_observations: np.ndarray  # (N, obs_dim) float32
    terminals: np.ndarray  # (N,) bool
    timeouts: np.ndarray  # (N,) bool
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        self.observations = np.asarray(self.observations)
        self.actions = np.asarray(self.actions)
        self.rewards = np.asarray(self.rewards)
        self.next_observations = np.asarray(self.next_observations)
        self.terminals = np.asarray(self.terminals)
        self.timeouts = np.asarray(self.timeouts)
        self.validate()
        ending = self.timeouts | self.terminals
        t = np.flatnonzero(self.terminals[:-1] & ~self.timeouts[:-1])  # terminals the next row may continue
        ending[t[(self.observations[t + 1] == self.next_observations[t]).all(axis=1)]] = False
        ends = np.flatnonzero(ending) + 1
        if ends.size == 0 or ends[-1] != self.n_transitions:
            ends = np.append(ends, self.n_transitions)
        self._ends = ends.astype(np.int64)  # exclusive episode ends
        self._starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
        self._fingerprint: str | None = None

    # ----------------------------------------------------------------- validation
    def validate(self) -> None:
        """Shapes agree, dtypes are right, values are finite; errors name the file and the field."""
        where = self.source

        def fail(msg: str) -> None:
            raise PrefMoEError(f"{where}: {msg}")

        if self.observations.ndim != 2:
            fail(f"field 'observations' must be 2-D (N, obs_dim), got shape {self.observations.shape}")
        n = self.observations.shape[0]
        if n == 0:
            fail("the dataset holds no transitions")
        if self.actions.ndim != 2:
            fail(f"field 'actions' must be 2-D (N, act_dim), got shape {self.actions.shape}")
        for name in FIELDS:
            arr = getattr(self, name)
            if arr.ndim == 0:
                fail(f"field '{name}' is a scalar, expected one row per transition ({n})")
            if arr.shape[0] != n:
                fail(f"field '{name}' has {arr.shape[0]} rows, 'observations' has {n}")
        if self.next_observations.shape != self.observations.shape:
            fail(
                f"field 'next_observations' has shape {self.next_observations.shape}, "
                f"'observations' {self.observations.shape}"
            )
        for name in ("rewards", "terminals", "timeouts"):
            if getattr(self, name).ndim != 1:
                fail(f"field '{name}' must be 1-D (N,), got shape {getattr(self, name).shape}")
        for name in ("observations", "actions", "rewards", "next_observations"):
            arr = getattr(self, name)
            if not np.issubdtype(arr.dtype, np.floating):
                fail(f"field '{name}' must be floating point, got dtype {arr.dtype}")
            if arr.dtype != np.float32:
                setattr(self, name, arr.astype(np.float32))
            bad = ~np.isfinite(getattr(self, name))
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                fail(f"field '{name}' holds {int(bad.sum())} non-finite values (first at row {row})")
        for name in ("terminals", "timeouts"):
            arr = getattr(self, name)
            if arr.dtype != np.bool_:
                if not (np.issubdtype(arr.dtype, np.number) and np.isin(arr, (0, 1)).all()):
                    fail(f"field '{name}' must be boolean (0/1), got dtype {arr.dtype}")
                setattr(self, name, arr.astype(bool))
        for key, value in self.infos.items():
            arr = np.asarray(value)
            if arr.ndim == 0 or arr.shape[0] != n:
                rows = "no" if arr.ndim == 0 else arr.shape[0]
                fail(f"field 'infos/{key}' has {rows} rows, 'observations' has {n}")
            self.infos[key] = arr

    # ----------------------------------------------------------------- sizes
    @property
    def n_transitions(self) -> int:
        return int(self.observations.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def n_episodes(self) -> int:
        return int(self._starts.size)

    def __len__(self) -> int:
        return self.n_transitions

    def __repr__(self) -> str:
        """Sizes, task and source (the dataclass repr would print every array)."""
        task = self.metadata.get("task") or self.env_id
        names = sorted(self.infos)
        more = f" (+{len(names) - 5} more)" if len(names) > 5 else ""
        infos = f", infos {', '.join(names[:5])}{more}" if names else ""
        return (f"OfflineDataset({self.source}: {self.n_transitions:,} transitions in {self.n_episodes} episodes, "
                f"obs_dim {self.obs_dim}, act_dim {self.act_dim}{f', task {task}' if task else ''}{infos})")

    # ----------------------------------------------------------------- episodes
    @property
    def episode_starts(self) -> np.ndarray:
        """(E,) index of each episode's first transition."""
        return self._starts

    @property
    def episode_ends(self) -> np.ndarray:
        """(E,) exclusive end index of each episode."""
        return self._ends

    @property
    def episode_lengths(self) -> np.ndarray:
        return self._ends - self._starts

    def episode_index(self) -> np.ndarray:
        """(N,) the episode each transition belongs to."""
        return np.repeat(np.arange(self.n_episodes), self.episode_lengths)

    def step_in_episode(self) -> np.ndarray:
        """(N,) position of each transition within its episode, 0 at the episode's first step."""
        return np.arange(self.n_transitions) - np.repeat(self._starts, self.episode_lengths)

    def episode_returns(self, rewards: np.ndarray | None = None) -> np.ndarray:
        """(E,) sum of rewards per episode (of `rewards` if given, e.g. a learned relabeling)."""
        r = self.rewards if rewards is None else np.asarray(rewards)
        return np.add.reduceat(r.astype(np.float64), self._starts)

    def episode_slice(self, i: int) -> slice:
        return slice(int(self._starts[i]), int(self._ends[i]))

    def iter_episodes(self) -> Iterator[dict[str, np.ndarray]]:
        """Each episode as a dict of array views (the D4RL fields plus `infos/*`)."""
        for i in range(self.n_episodes):
            yield self.episode(i)

    def episode(self, i: int) -> dict[str, np.ndarray]:
        sl = self.episode_slice(self._episode_index(i))
        out = {name: getattr(self, name)[sl] for name in FIELDS}
        out.update({f"infos/{k}": v[sl] for k, v in self.infos.items()})
        return out

    def episode_dataset(self, i: int) -> OfflineDataset:
        """Episode `i` alone as a dataset (array views, the same metadata and source). Windows and segments never
        cross an episode's end, so what a reward model reads on it is what it reads on that episode here."""
        sl = self.episode_slice(self._episode_index(i))
        return OfflineDataset(*(getattr(self, name)[sl] for name in FIELDS), {k: v[sl] for k, v in self.infos.items()},
                              dict(self.metadata), self.source)

    def _episode_index(self, i: int) -> int:
        """`i`, unless no episode has that index (PrefMoEError naming the file and the count)."""
        if not 0 <= i < self.n_episodes:
            raise PrefMoEError(f"{self.source}: episode {i} out of range (the dataset has {self.n_episodes})")
        return i

    # ----------------------------------------------------------------- segments
    def segment_starts(self, length: int) -> np.ndarray:
        """All start indices of `length`-step segments that lie inside one episode (never cross an end)."""
        if length < 1:
            raise PrefMoEError(f"segment length must be positive, got {length}")
        counts = np.maximum(self.episode_lengths - length + 1, 0)
        if counts.sum() == 0:
            return np.zeros(0, dtype=np.int64)
        offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        return np.repeat(self._starts, counts) + offsets

    def check_segments(self, starts: np.ndarray, length: int, what: str = "segment") -> None:
        """Raise unless every segment [start, start + length) lies inside the dataset and inside one episode."""
        if length < 1:
            raise PrefMoEError(f"{self.source}: {what} length must be positive, got {length}")
        starts = np.asarray(starts, dtype=np.int64).reshape(-1)
        bad = (starts < 0) | (starts > self.n_transitions - length)  # not starts + length: it overflows near 2**63
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise PrefMoEError(
                f"{self.source}: {what} {i} starts at {int(starts[i])} with length {length}, outside the "
                f"dataset's {self.n_transitions} transitions"
            )
        ep = np.searchsorted(self._ends, starts, side="right")
        crosses = starts + length > self._ends[ep]
        if crosses.any():
            i = int(np.flatnonzero(crosses)[0])
            raise PrefMoEError(
                f"{self.source}: {what} {i} [{int(starts[i])}, {int(starts[i]) + length}) crosses the end of "
                f"episode {int(ep[i])} at {int(self._ends[ep[i]])}"
            )

    def segments(self, starts: np.ndarray, length: int, fields: tuple[str, ...] = ("observations", "actions")
                 ) -> dict[str, np.ndarray]:
        """Gather segments: each field as (B, length, ...) arrays; `timesteps` (B, length) counts 1..length.

        The starts are not checked here (this runs per batch); starts from `segment_starts` or checked once with
        `check_segments` never cross an episode end.
        """
        starts = np.asarray(starts, dtype=np.int64)
        idx = starts[:, None] + np.arange(length)[None, :]  # (B, T)
        out: dict[str, np.ndarray] = {}
        for name in fields:
            arr = self.infos[name[len("infos/"):]] if name.startswith("infos/") else getattr(self, name)
            out[name] = arr[idx]
        out["timesteps"] = np.broadcast_to(np.arange(1, length + 1), idx.shape).copy()
        return out

    # ----------------------------------------------------------------- identity
    def fingerprint(self) -> str:
        """A content hash of the transitions (not the metadata): pools and runs check it on load."""
        if self._fingerprint is None:
            h = hashlib.sha256()
            for name in FIELDS:
                arr = np.ascontiguousarray(getattr(self, name))
                h.update(f"{name}:{arr.dtype.str}:{arr.shape}".encode())
                h.update(arr.tobytes())
            self._fingerprint = h.hexdigest()[:16]
        return self._fingerprint

    def episode_successes(self) -> np.ndarray | None:
        """(E,) whether each episode reaches `infos["success"]` at some step (any column of a 2-d flag); None
        when the dataset records no success."""
        if "success" not in self.infos:
            return None
        success = np.asarray(self.infos["success"], dtype=np.float64).reshape(self.n_transitions, -1)
        return np.maximum.reduceat(success.max(axis=1), self.episode_starts) > 0

    @property
    def env_id(self) -> str | None:
        value = self.metadata.get("env_id")
        return str(value) if value is not None else None

    def with_rewards(self, rewards: np.ndarray, metadata: dict[str, Any] | None = None) -> OfflineDataset:
        """A copy sharing every array but the rewards, with extra metadata (a relabeling)."""
        meta = dict(self.metadata)
        meta.update(metadata or {})
        return OfflineDataset(
            self.observations, self.actions, np.asarray(rewards, dtype=np.float32), self.next_observations,
            self.terminals, self.timeouts, dict(self.infos), meta, self.source,
        )
