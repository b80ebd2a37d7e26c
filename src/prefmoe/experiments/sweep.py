"""Run a sweep of pipeline cells into one folder, resumably, on this machine or on Ray.

Layout of a sweep folder:

    spec.json                 the spec, the run-time overrides of the latest call and the cells every call so far
                              asked for (runners with different --tasks or --seeds add theirs to one list)
    cells/<cell_id>/          the cell's pipeline run folder (stages resume inside it) and its log.txt; a
                              `.lock` while a runner holds the cell (cell_lock.py)
    rewards/<reward_id>/      the pool and reward model of every cell with that reward id: cells that differ only
                              in what happens after the reward model (the readout, say) train it once
    results/<cell_id>.json    one finished run: config, result, timings (written atomically; rewritten only when
                              it is damaged or incomplete, by running the cell again); `reused_from` names the
                              sweep folder it was copied from (`--reuse`) instead of being run here
    failures/<cell_id>.json   the error of a cell's latest failed try (removed when it later succeeds)
    missing/<cell_id>.json    a cell whose task has no dataset here, with the reason (checked again every call)
    stale/<cell_id>--<tag>/   a finished cell set aside because its dataset file now holds other data (tag:
                              data-<the old content hash>), its task's dataset recipe (tag: the old recipe), its
                              reward model's settings (tag: reward-<hash>) or its policy settings (tag:
                              policy-<hash>) changed since: its record and folder, and for a data or reward change
                              the shared reward folder too, kept (the cell runs again under the current presets)
    stale/<reward_id>--<tag>/ a shared reward folder set aside (tag: reward-<hash>, or the dataset recipe it was
                              trained on when the task's preset now builds another) when no record held it
    .gitignore                keeps a sweep folder inside a repository small: checkpoints, pools, relabeled datasets
                              and locks stay out, the records and the cells' JSON, CSV and log files go in

A cell with a complete result record is skipped, so a killed sweep restarted with the same command redoes no
finished run; a record that does not parse or lacks its result is reported and the cell runs again (its folder
resumes, and its stages are reused only where their outputs verify).
Several runners may share one folder (two `prefmoe bench` calls with overlapping cells, or machines on a shared
disk): a cell another runner holds, or finishes meanwhile, is left to it and counted as `elsewhere`.
A runner with a deadline (`until`, cost.Deadline) starts a cell only when its estimate from the finished records
here and in the --reuse folders ends by then; the others are counted as `deferred` and left for a later call.
A result holds nothing that depends on where or when it ran except `timings` (which name the machine); the local
and Ray backends write the same bytes elsewhere.

Results that outlive a machine: commit the sweep folder (its .gitignore leaves out everything large). On another
machine, `prefmoe bench SPEC --out FOLDER` with the same options reads `results/` and runs only the cells without a
record; `prefmoe report FOLDER` needs nothing but the records. The cell ids include the thread count and the device,
so a rerun with other `--threads` or on a GPU makes new cells instead of reusing these. They do not include the
recipe of a dataset the pipeline builds on demand (MetaWorld's `TASK_PRESETS`) nor the preset values a cell leaves
unset (IQL's steps, a task's beta, a reward model's epochs), so a record names the file it used and the reward-model
and policy settings it trained with, and a record made from another recipe, or with other settings, than the presets
now give is stale: set aside, and the cell runs again. A shared reward folder trained with other settings is set
aside the same way, a relabeled dataset is reused only with the reward model that made it, and a policy run
only on the relabeled dataset it trained on (a reward model trained again, on another machine, relabels anew).
"""

from __future__ import annotations

import contextlib
import functools
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from prefmoe.atomic import read_json, write_json, write_text
from prefmoe.data.locate import DataLocator, load_dataset, parse_cache_name
from prefmoe.device import machine_name
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.experiments.cell_lock import cell_lock, is_held
from prefmoe.experiments.cost import Deadline, StageTimes, hours
from prefmoe.experiments.pipeline import (
    REFERENCE_METHODS,
    REWARD_DIR,
    REWARD_METRICS,
    PipelineConfig,
    data_recipe,
    find_dataset,
    free_name,
    policy_config,
    reward_settings,
    run_pipeline,
)
from prefmoe.experiments.record_schema import result_problem, shown
from prefmoe.experiments.spec import Cell, Spec, cell_parts, digest, reward_id
from prefmoe.run_folder import setting_diff
from prefmoe.training.run import run_settings

BACKENDS = ("local", "ray")
RESULTS, FAILURES, MISSING, CELLS, REWARDS, STALE = "results", "failures", "missing", "cells", "rewards", "stale"
UNCOMPARED_SETTINGS = ("log_every", "checkpoint_every", "eval_batch_size")
"""Reward-model and policy config fields that change no number of a run (resumes after kill -9 give identical
results; evaluation batches change no prediction)."""
GITIGNORE = """# Written by prefmoe's sweep runner: records and the cells' small files stay, large files stay out.
**/checkpoints/
*.safetensors
*.hdf5
*.safetensors.*
*.hdf5.*
.lock
events.out.tfevents.*
"""
"""A sweep folder's .gitignore (`*.hdf5.*`: set-aside copies such as `relabeled.hdf5.stale`). The runner writes it
where there is none and brings up to date one an older runner wrote (same first line); any other is the user's."""


@dataclass(frozen=True)
class SweepLayout:
    """The paths of a sweep folder."""

    root: Path

    def result(self, cell_id: str) -> Path:
        return self.root / RESULTS / f"{cell_id}.json"

    def failure(self, cell_id: str) -> Path:
        return self.root / FAILURES / f"{cell_id}.json"

    def missing(self, cell_id: str) -> Path:
        return self.root / MISSING / f"{cell_id}.json"

    def cell_dir(self, cell_id: str) -> Path:
        return self.root / CELLS / cell_id

    def reward_dir(self, reward_id: str) -> Path:
        return self.root / REWARDS / reward_id

    def reward_trained(self, reward_id: str) -> bool:
        """Whether the shared reward folder holds a trained model's evaluation (its reward stage is done)."""
        return (self.reward_dir(reward_id) / REWARD_METRICS).exists()

    def stale_dir(self, cell_id: str, tag: str) -> Path:
        return self.root / STALE / f"{cell_id}--{tag}"


@dataclass
class SweepSummary:
    """What one call of `run_sweep` did."""

    total: int = 0
    skipped: int = 0
    """Cells whose result already existed."""
    done: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    elsewhere: list[str] = field(default_factory=list)
    """Cells another runner of the same folder held, or finished, when this call came to them."""
    deferred: list[str] = field(default_factory=list)
    """Cells not started because their estimate would end after the deadline (`until`)."""
    reused: list[str] = field(default_factory=list)
    """Cells whose record was copied from another sweep folder (`reuse`); also counted in `skipped`."""

    def to_json(self) -> dict[str, Any]:
        return {"total": self.total, "skipped": self.skipped, "done": self.done, "failed": self.failed,
                "missing": self.missing, "elsewhere": self.elsewhere, "deferred": self.deferred,
                "reused": self.reused}


def missing_reason(config: PipelineConfig, locator: DataLocator) -> str | None:
    """Why the cell's task has no dataset here (None: a file is found, or the pipeline builds it on demand)."""
    task = config.task_spec()
    if config.dataset is not None:  # an explicit file: a wrong path is the cell's failure, not a gap
        return None
    try:
        locator.resolve(task.name)
    except PrefMoEError as exc:
        if task.builder == "metaworld":  # the pipeline builds MetaWorld data itself in a minute or two
            return None
        return str(exc)
    return None


def record_problem(record: Any, kind: str = RESULTS, cell: Cell | None = None,
                   locator: DataLocator | None = None) -> str | None:
    """Why `record` is not a complete record of `kind` (of `cell`, when given: a current one, `stale_reason`, its
    data judged through `locator` when given), or None when it is one."""
    if not isinstance(record, dict):
        return f"holds a JSON {type(record).__name__}, not a record"
    missing = [k for k in ("cell_id", "status", "config", *(("result",) if kind == RESULTS else ())) if k not in record]
    if missing:
        return f"no {', '.join(missing)}"
    if not isinstance(record["cell_id"], str) or not isinstance(record["status"], str):
        return "its cell_id and status are not strings"
    for key in ("reason", "error"):  # a failure's or a missing cell's
        if record.get(key) is not None and not isinstance(record[key], str):
            return f"its {key} is {shown(record[key])}, not a string"
    config = record["config"]
    if not isinstance(config, dict) or not all(isinstance(config.get(k), str) for k in ("task", "model")):
        return "its config names no task and model"
    if "seed" not in config:
        return "its config names no seed"
    wrong = PipelineConfig.wrong_type(config)
    if wrong is not None:
        return f"its config's {wrong.field} is {shown(wrong.value)}, not {wrong.rule}"
    nested = next((k for k, v in config.items() if isinstance(v, dict | list)), None)
    if nested is not None:  # a key no field has (a later version's, a removed one's) may still name a report column
        return f"its config's {nested} is {shown(config[nested])}, not a single value"
    if isinstance(record.get("result"), dict):
        problem = result_problem(record["result"])
        if problem is not None:
            return problem
    if cell is not None and record["cell_id"] != cell.cell_id:
        return f"it is the record of cell {record['cell_id']!r}"
    if kind == RESULTS:
        result = record["result"]
        stage = (cell.config.stage if cell is not None else config.get("stage")) or "all"
        needed = "eval" if stage == "all" else "reward"
        if record["status"] != "done":
            return f"status {record['status']!r}, not 'done'"
        if not isinstance(result, dict) or not isinstance(result.get(needed), dict):
            return f"its result holds no {needed}"
        if cell is not None:
            stale = stale_reason(record, cell, locator)
            if stale is not None:
                return stale[1]
    return None


def stale_reason(record: dict[str, Any], cell: Cell, locator: DataLocator | None = None) -> tuple[str, str] | None:
    """Why a finished record of `cell` no longer is the run the cell's config now makes, as (tag, words): the
    dataset file it would use now holds other data (`stale_data`, given `locator`), its dataset recipe
    (`stale_recipe`), its reward model's or its policy's settings (`stale_settings`) differ from what the current
    presets give; None when none does. The tag names the folder it is set aside in (`stale/<cell_id>--<tag>/`)."""
    if locator is not None:
        changed = stale_data(record, cell, locator)
        if changed is not None:
            used, path = changed
            return f"data-{used}", f"made from dataset content {used}, but {path} now holds other data"
    old = stale_recipe(record, cell)
    if old is not None:
        return old, f"made from {recipe_words(old, cell)}"
    stale = stale_settings(record, cell)
    if stale is None:
        return None
    stage, changed = stale
    used = record["result"][SETTINGS_KEYS[stage]]
    return f"{stage}-{digest(used)}", f"its {stage} {changed_words(changed)}"


SETTINGS_KEYS = {"reward": "reward_settings", "policy": "policy_config"}
"""Where a record's result keeps the settings each stage trained with."""


def stale_settings(record: dict[str, Any], cell: Cell) -> tuple[str, dict[str, tuple[Any, Any]]] | None:
    """The first stage (`reward`, then `policy`) whose settings in a finished record (`SETTINGS_KEYS`) differ from
    what the presets now give the cell (`pipeline.reward_settings`, `pipeline.policy_config`), with the fields that
    differ (field: (the record's, the current)); None when none differs. A stage the record does not carry settings
    for (a reference method's reward, a reward-stage cell's policy, a record made before records carried them)
    cannot be judged and is not compared; nor are `UNCOMPARED_SETTINGS`."""
    result = record["result"]
    changed = changed_settings(result.get(SETTINGS_KEYS["reward"]), reward_settings(cell.config))
    if changed:
        return "reward", changed
    if (cell.config.stage or "all") == "reward":
        return None
    changed = changed_settings(result.get(SETTINGS_KEYS["policy"]),
                               policy_config(cell.config, get_task(cell.config.task)).to_dict())
    return ("policy", changed) if changed else None


def changed_settings(used: Any, now: dict[str, Any] | None) -> dict[str, tuple[Any, Any]]:
    """Fields (nested ones as `part.field`) whose value in `now` differs from `used`'s, only the fields `now` has
    judged (`run_folder.setting_diff` with `only_now`), none of `UNCOMPARED_SETTINGS`; {} when either is missing."""
    if not isinstance(used, dict) or now is None:
        return {}
    return setting_diff(used, now, ignore_keys=UNCOMPARED_SETTINGS, only_now=True)


def changed_words(changed: dict[str, tuple[Any, Any]]) -> str:
    """`trained with a=1, but the presets now give a=2` for `changed` (field: (old, new))."""
    was = ", ".join(f"{k}={a!r}" for k, (a, _) in changed.items())
    now = ", ".join(f"{k}={b!r}" for k, (_, b) in changed.items())
    return f"trained with {was}, but the presets now give {now}"


def stale_reward_folder(layout: SweepLayout, cell: Cell) -> tuple[str, str] | None:
    """(tag, words) when the shared reward folder of `cell` holds a reward model trained on another dataset recipe
    (tag: the old recipe) or with other settings (tag: reward-<hash>) than the presets now give it (its
    `reward/config.json`); None when it is current, absent or holds no run yet."""
    now = reward_settings(cell.config)
    path = layout.reward_dir(reward_id(cell.config)) / REWARD_DIR / "config.json"
    if now is None or not path.exists():
        return None
    try:
        run = read_json(path)
    except PrefMoEError:  # unreadable: the reward run's own resume check reports it
        return None
    old = stale_dataset(run.get("dataset"), cell)
    if old is not None:  # its pool and model index the old recipe's dataset
        return old, f"its reward model was trained on {recipe_words(old, cell)}"
    used = run_settings(run)
    changed = changed_settings(used, now)
    return (f"reward-{digest(used)}", f"its reward model {changed_words(changed)}") if changed else None


def stale_dataset(path: Any, cell: Cell) -> str | None:
    """The recipe of the dataset file `path` when the pipeline now builds the cell's task from another one (its
    preset changed); None when it is the same, or the data was a given or found file (no cache name to read a
    recipe from: `data.locate.cache_path`)."""
    if cell.config.dataset is not None:
        return None
    expected = data_recipe(get_task(cell.config.task))
    parsed = parse_cache_name(Path(path).name) if isinstance(path, str) else None
    if expected is None or parsed is None or parsed[1] == expected:
        return None
    return parsed[1]


def recipe_words(old: str, cell: Cell) -> str:
    """`dataset recipe OLD, but TASK's preset now builds NEW`."""
    return f"dataset recipe {old}, but {cell.config.task}'s preset now builds {data_recipe(get_task(cell.config.task))}"


@functools.cache
def _content_hash(path: str, size: int, mtime_ns: int) -> str:
    return load_dataset(path).fingerprint()


def file_fingerprint(path: Path) -> str:
    """The content hash of the dataset file at `path` (`OfflineDataset.fingerprint`), read once per process for
    each size and modification time of the file."""
    stat = path.stat()
    return _content_hash(str(path), stat.st_size, stat.st_mtime_ns)


def stale_data(record: dict[str, Any], cell: Cell, locator: DataLocator) -> tuple[str, Path] | None:
    """(the content hash a finished record of `cell` was made from, the file) when the dataset file the cell would
    use now (`pipeline.find_dataset`: a file replaced in place, say a rebuilt one under ../shared/data) holds other
    data; None when it holds the same, when no file is found without building one, when the record carries no hash
    (made before records did), or when the file is one the pipeline builds into the cache: those are named by their
    recipe, which `stale_recipe` checks, and a rebuild on another CPU may differ in the last bits of its floats
    without being other data."""
    dataset = record["result"].get("dataset")
    used = dataset.get("fingerprint") if isinstance(dataset, dict) else None
    if not isinstance(used, str):
        return None
    try:
        path = find_dataset(cell.config.task_spec(), locator, cell.config.dataset)
        if path is None or path.resolve().is_relative_to(locator.cache_dir.resolve()):
            return None
        now = file_fingerprint(path)
    except (PrefMoEError, OSError):  # unreadable here: the run itself reports it
        return None
    return None if now == used else (used, path)


def stale_recipe(record: dict[str, Any], cell: Cell) -> str | None:
    """The dataset recipe a finished record of `cell` was made from, when the pipeline now builds the cell's task
    from another one (`stale_dataset` of the file the record's result names)."""
    dataset = record["result"].get("dataset")
    return stale_dataset(dataset.get("path") if isinstance(dataset, dict) else None, cell)


def set_aside_stale(layout: SweepLayout, cell: Cell, write: Callable[[str], None],
                    locator: DataLocator | None = None) -> None:
    """Move a stale record of `cell` and its folder to `stale/<cell_id>--<tag>/` (`stale_reason`), with the shared
    reward folder when the reward model is what is stale; and a shared reward folder trained with other settings
    (`stale_reward_folder`) to `stale/<reward_id>--<tag>/`, with the cell's folder (relabeled by that model) and any
    record of it (one too old to carry the settings it was made with). The cell then runs again, on its task's
    current dataset and settings, in fresh folders (nothing is deleted)."""
    path = layout.result(cell.cell_id)
    try:
        record = read_json(path)
    except PrefMoEError:
        record = None
    stale = (None if record is None or record_problem(record, RESULTS) is not None
             else stale_reason(record, cell, locator))
    shared = None if cell.config.model in REFERENCE_METHODS else layout.reward_dir(reward_id(cell.config))
    if stale is not None:
        tag, why = stale
        target = _fresh(layout.stale_dir(cell.cell_id, tag))
        path.replace(target / path.name)
        moved = [layout.cell_dir(cell.cell_id)]
        if tag.startswith(("reward-", "data-")) and shared is not None:  # its pool and model are stale too
            moved.append(shared)
        for folder in moved:
            if folder.is_dir():
                folder.replace(target / folder.parent.name)
        write(f"[sweep] {cell.cell_id}: {why}; set aside in {target}, the cell runs again")
    folder_stale = None if shared is None else stale_reward_folder(layout, cell)
    if folder_stale is not None and shared is not None:
        tag, why = folder_stale
        target = _fresh(layout.stale_dir(shared.name, tag))
        shared.replace(target / REWARDS)
        if path.exists():  # a record made with that model, from before records carried the reward settings
            path.replace(target / path.name)
        if layout.cell_dir(cell.cell_id).is_dir():
            layout.cell_dir(cell.cell_id).replace(target / CELLS)
        write(f"[sweep] {shared.name}: {why}; set aside in {target}, the reward model trains again")


def _fresh(target: Path) -> Path:
    """`pipeline.free_name(target)` (set aside before for the same reason: keep both), created."""
    fresh = free_name(target)
    fresh.mkdir(parents=True)
    return fresh


def is_finished(layout: SweepLayout, cell: Cell, write: Callable[[str], None] | None = None) -> bool:
    """Whether the cell has a complete result record; a damaged or incomplete one is reported through `write` and
    does not count (the cell runs again and its record is rewritten)."""
    path = layout.result(cell.cell_id)
    if not path.exists():
        return False
    try:
        problem = record_problem(read_json(path), RESULTS, cell)
    except PrefMoEError as exc:
        problem = str(exc).removeprefix(f"{path}: ")
    if problem is not None and write is not None:
        write(f"[sweep] {path}: {problem}; running the cell again")
    return problem is None


def cell_state(layout: SweepLayout, cell: Cell, locator: DataLocator | None = None) -> str:
    """`done`, `stale` (a finished record the next run sets aside: `stale_reason`), `missing` (no dataset through
    `locator`, when given), `running` (a runner holds it now), `failed` or `todo`."""
    try:
        record = read_json(layout.result(cell.cell_id))
    except PrefMoEError:  # absent or unreadable
        record = None
    if record is not None and record_problem(record, RESULTS, cell, locator) is None:
        return "done"
    if record is not None and record_problem(record) is None and stale_reason(record, cell, locator) is not None:
        return "stale"
    if locator is not None and missing_reason(cell.config, locator) is not None:
        return "missing"
    if is_held(layout.cell_dir(cell.cell_id)):
        return "running"
    return "failed" if layout.failure(cell.cell_id).exists() else "todo"


def run_cell(cell: Cell, sweep_dir: str | Path, locator: DataLocator) -> dict[str, Any]:
    """Run one cell into its folder; returns the record to store (status `done` or `failed`), or status
    `elsewhere` (not stored) when another runner holds the cell or has finished it; never raises."""
    layout = SweepLayout(Path(sweep_dir))
    out = layout.cell_dir(cell.cell_id)
    out.mkdir(parents=True, exist_ok=True)
    with cell_lock(out) as holder:
        if holder is not None or is_finished(layout, cell):
            return {"cell_id": cell.cell_id, "status": "elsewhere", "holder": holder}
        return _run_held_cell(cell, layout, locator)


def run_cell_by(cell: Cell, sweep_dir: str | Path, locator: DataLocator, deadline: Deadline | None
                ) -> dict[str, Any]:
    """`run_cell`, unless `deadline` is given and the cell's estimate, judged now, ends after it: then status
    `deferred` (not stored). Its reward model counts when the shared reward folder holds no trained one yet."""
    if deadline is not None:
        pending = not SweepLayout(Path(sweep_dir)).reward_trained(reward_id(cell.config))
        if not deadline.fits(cell.config, pending):
            return {"cell_id": cell.cell_id, "status": "deferred"}
    return run_cell(cell, sweep_dir, locator)


def _run_held_cell(cell: Cell, layout: SweepLayout, locator: DataLocator) -> dict[str, Any]:
    out = layout.cell_dir(cell.cell_id)
    t0 = time.time()
    with (out / "log.txt").open("a") as log_file:
        def log(message: str) -> None:
            log_file.write(message + "\n")
            log_file.flush()

        log(f"== {time.strftime('%Y-%m-%d %H:%M:%S')} cell {cell.cell_id}")
        try:
            shared = None if cell.config.model in REFERENCE_METHODS else layout.reward_dir(reward_id(cell.config))
            result = run_pipeline(cell.config, out, locator, log=log, progress=False, reward_root=shared)
        except Exception as exc:  # noqa: BLE001  (a failed cell is recorded; the sweep goes on)
            log(traceback.format_exc())
            return {"cell_id": cell.cell_id, "status": "failed", "config": cell.config.to_dict(),
                    "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(),
                    "timings": {"started": t0, "wall_s": round(time.time() - t0, 2), "machine": machine_name()}}
    # paths inside the cell folder relative to it, others inside the sweep folder (rewards/...) relative to that
    result = _relative_to(_relative_to(dict(result), str(out) + "/"), str(layout.root) + "/")
    stages = result.pop("stages", {})
    return {"cell_id": cell.cell_id, "status": "done", "config": cell.config.to_dict(), "result": result,
            "timings": {"started": t0, "wall_s": round(time.time() - t0, 2), "stages": stages,
                        "machine": machine_name()}}


def _relative_to(obj: Any, prefix: str) -> Any:
    """Paths inside the cell folder written relative to it, so a record does not depend on where the sweep ran."""
    if isinstance(obj, dict):
        return {k: _relative_to(v, prefix) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_relative_to(v, prefix) for v in obj]
    if isinstance(obj, str) and obj.startswith(prefix):
        return obj.removeprefix(prefix)
    return obj


def store_record(layout: SweepLayout, record: dict[str, Any]) -> None:
    """Write a cell's record where it belongs; a success clears an earlier failure."""
    cell = record["cell_id"]
    if record["status"] == "done":
        write_json(layout.result(cell), record)
        with contextlib.suppress(FileNotFoundError):
            layout.failure(cell).unlink()
    else:
        write_json(layout.failure(cell), record)


def load_records(sweep_dir: str | Path, kind: str = RESULTS, skip_damaged: bool = False) -> list[dict[str, Any]]:
    """Every record of one kind (`results`, `failures`, `missing`) in a sweep folder, in cell-id order. A record
    that does not parse or is incomplete raises, or with `skip_damaged` is left out (its cell runs again anyway)."""
    folder = Path(sweep_dir) / kind
    if not folder.is_dir():
        return []
    records = []
    for path in sorted(folder.glob("*.json")):
        try:
            record = read_json(path)
        except PrefMoEError as exc:
            if skip_damaged:
                continue
            raise PrefMoEError(f"{exc} (delete it to rerun that cell)") from None
        problem = record_problem(record, kind)
        if problem is not None:
            if skip_damaged:
                continue
            raise PrefMoEError(f"{path}: not a complete {kind.rstrip('s')} record ({problem}); delete it to rerun "
                               "that cell")
        records.append(record)
    return records


def stage_times(folders: Sequence[str | Path]) -> StageTimes:
    """The stage times of the finished records in these sweep folders (damaged records left out)."""
    return StageTimes.from_records(record for folder in folders for record in load_records(folder, skip_damaged=True))


class Progress:
    """A live status line: cells done / running / failed / missing and the time left at the current pace."""

    def __init__(self, total: int, skipped: int, show: bool, write: Callable[[str], None]) -> None:
        self.total, self.skipped, self.show, self.write = total, skipped, show, write
        self.done = self.failed = self.missing = self.running = self.elsewhere = self.deferred = 0
        self.t0 = time.time()
        self.bar = None
        if show:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=skipped, desc="sweep", unit="cell", dynamic_ncols=True)

    def line(self) -> str:
        finished = self.done + self.failed
        todo = self.total - self.skipped - self.missing - self.elsewhere - self.deferred - finished
        elapsed = time.time() - self.t0
        left = f"{hours(elapsed / finished * todo)} left" if finished else "time left unknown"
        other = (f", {self.elsewhere} left to another runner" if self.elsewhere else "") + (
            f", {self.deferred} deferred past the deadline" if self.deferred else "")
        return (f"{self.skipped + self.done}/{self.total} done ({self.skipped} reused), {self.running} running, "
                f"{self.failed} failed, {self.missing} missing{other}; {left}")

    def update(self, event: str, cell_id: str = "") -> None:
        ended = event in ("done", "failed", "elsewhere", "deferred")  # a started cell no longer running here
        counted = ended or event == "missing"
        if counted:
            setattr(self, event, getattr(self, event) + 1)
        if event == "start":
            self.running += 1
        if ended:
            self.running -= 1
        if self.bar is not None:
            if counted:
                self.bar.update(1)
            self.bar.set_postfix_str(f"running {self.running}, failed {self.failed}, missing {self.missing}")
        elif event != "start":
            self.write(f"[sweep] {event} {cell_id}: {self.line()}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _written_spec(path: Path) -> dict[str, Any] | None:
    """The folder's spec.json as earlier calls wrote it; None when there is none or it is unreadable."""
    try:
        return read_json(path) if path.exists() else None  # read_json refuses a non-object
    except PrefMoEError:
        return None


def _cells_asked_before(written: dict[str, Any] | None) -> list[str]:
    """The cell ids earlier calls listed in a `_written_spec` ([] without one)."""
    cells = [] if written is None else written.get("cells", [])
    return [c for c in cells if isinstance(c, str)] if isinstance(cells, list) else []


@dataclass(frozen=True)
class Selection:
    """The cells a sweep folder holds (a record in results/, failures/ or missing/) or earlier calls asked for (its
    spec.json), with their tasks, models and seeds in first-seen order."""

    cells: frozenset[str]
    tasks: list[str]
    models: list[str]
    seeds: list[int]


def folder_selection(root: Path, spec_name: str) -> Selection | None:
    """`Selection` of the folder `root` when earlier calls of the spec `spec_name` wrote it; None for a new folder
    or one another spec wrote. A rerun that names no --tasks, --models or --seeds runs these cells again (the
    finished ones are skipped), so it resumes the sweep instead of widening it to the whole spec; one that names
    some of them takes the others' values from here."""
    written = _written_spec(root / "spec.json")
    if written is None or written.get("name") != spec_name:
        return None
    held = [f.stem for kind in (RESULTS, FAILURES, MISSING) for f in sorted((root / kind).glob("*.json"))]
    ids = list(dict.fromkeys(_cells_asked_before(written) + held))
    parts = {i: p for i, p in zip(ids, map(cell_parts, ids), strict=True) if p is not None}
    if not parts:
        return None
    tasks, models, seeds = (list(dict.fromkeys(column)) for column in zip(*parts.values(), strict=True))
    return Selection(frozenset(parts), tasks, models, seeds)


def reusable_record(cell: Cell, sources: Sequence[str | Path], locator: DataLocator | None = None
                    ) -> tuple[Path, dict[str, Any]] | None:
    """(source folder, record) of the first complete, current record of `cell` in the sweep folders `sources`
    (`record_problem`, its data judged through `locator` when given), or None when none has one.

    The cell id hashes the whole pipeline config, so an equal id is the same run (Table 1 takes its oracle, zero
    and BC columns from the headroom sweep this way instead of running them again)."""
    for source in map(Path, sources):
        try:
            record = read_json(SweepLayout(source).result(cell.cell_id))
        except PrefMoEError:  # absent or unreadable there: not reusable
            continue
        if record_problem(record, RESULTS, cell, locator) is None:
            return source, record
    return None


def reuse_record(layout: SweepLayout, cell: Cell, sources: Sequence[str | Path],
                 locator: DataLocator | None = None) -> Path | None:
    """Copy `reusable_record`'s record into this sweep's `results/`, marked `reused_from` (the source folder's
    name); the source folder, or None when none has one."""
    found = reusable_record(cell, sources, locator)
    if found is None:
        return None
    source, record = found
    write_json(layout.result(cell.cell_id), {**record, "reused_from": source.resolve().name})
    return source


def run_sweep(spec: Spec, cells: list[Cell], out: str | Path, locator: DataLocator, backend: str = "local",
              address: str | None = None, gpus_per_cell: float | None = None, progress: bool = True,
              write: Callable[[str], None] = print, overrides: dict[str, Any] | None = None,
              reuse: Sequence[str | Path] = (), until: float | None = None) -> SweepSummary:
    """Run every cell without a result into `out`; failures and missing datasets are recorded, not raised. A cell
    with a record in one of the sweep folders `reuse` takes a copy of it instead of running (`reuse_record`).
    With `until` (seconds since the epoch), a cell starts only if its estimate ends by then (`run_cell_by`)."""
    if backend not in BACKENDS:
        raise PrefMoEError(f"unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
    layout = SweepLayout(Path(out))
    for source in map(Path, reuse):
        if not (source / RESULTS).is_dir():
            raise PrefMoEError(f"{source}: not a sweep folder (no {RESULTS}/ inside) to reuse cells from")
    layout.root.mkdir(parents=True, exist_ok=True)
    ignore = layout.root / ".gitignore"
    current = ignore.read_text() if ignore.exists() else None
    if current is None or (current != GITIGNORE and current.startswith(GITIGNORE.splitlines()[0])):
        write_text(ignore, GITIGNORE)
    before = _cells_asked_before(_written_spec(layout.root / "spec.json"))
    asked = list(dict.fromkeys(before + [c.cell_id for c in cells]))
    write_json(layout.root / "spec.json", {**spec.to_json(), "overrides": overrides or {}, "cells": asked})
    summary = SweepSummary(total=len(cells))
    todo: list[Cell] = []
    for cell in cells:
        set_aside_stale(layout, cell, write, locator)
        if is_finished(layout, cell, write):
            summary.skipped += 1
            continue
        if reuse_record(layout, cell, reuse, locator) is not None:
            summary.skipped += 1
            summary.reused.append(cell.cell_id)
            continue
        reason = missing_reason(cell.config, locator)
        if reason is not None:
            write_json(layout.missing(cell.cell_id), {"cell_id": cell.cell_id, "status": "missing",
                                                      "config": cell.config.to_dict(), "reason": reason})
            summary.missing.append(cell.cell_id)
            continue
        with contextlib.suppress(FileNotFoundError):
            layout.missing(cell.cell_id).unlink()
        todo.append(cell)
    bar = Progress(len(cells), summary.skipped, progress, write)
    bar.missing = len(summary.missing)
    if bar.bar is not None:
        bar.bar.update(len(summary.missing))
    if summary.missing:
        write(f"[sweep] {len(summary.missing)} cells have no dataset here (reasons in {layout.root / MISSING})")
    try:
        run = _run_ray if backend == "ray" else _run_local
        deadline = None if until is None else Deadline(until, stage_times([layout.root, *reuse]))
        for record in run(todo, layout, locator, address, gpus_per_cell, bar, deadline):
            if record["status"] in ("elsewhere", "deferred"):
                getattr(summary, record["status"]).append(record["cell_id"])
            else:
                store_record(layout, record)
                (summary.done if record["status"] == "done" else summary.failed).append(record["cell_id"])
            bar.update(record["status"], record["cell_id"])
    finally:
        bar.close()
    return summary


def _run_local(cells: list[Cell], layout: SweepLayout, locator: DataLocator, _address: str | None,
               _gpus: float | None, bar: Progress, deadline: Deadline | None) -> Iterator[dict[str, Any]]:
    for cell in cells:
        bar.update("start", cell.cell_id)
        yield run_cell_by(cell, layout.root, locator, deadline)


def _run_ray(cells: list[Cell], layout: SweepLayout, locator: DataLocator, address: str | None,
             gpus_per_cell: float | None, bar: Progress, deadline: Deadline | None) -> Iterator[dict[str, Any]]:
    """Each cell a Ray task asking for its thread count in CPUs and, for cells on cuda, a GPU; the deadline is
    judged when the task starts."""
    try:
        import ray
    except ImportError:
        raise PrefMoEError("--backend ray needs the `ray` package (pip install 'ray[default]')") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(run_cell_by)
        pending = {}
        for cell in cells:
            gpus = gpus_per_cell if gpus_per_cell is not None else _default_gpus(cell.config.device)
            options = {"num_cpus": cell.config.threads or 1, "num_gpus": gpus, "max_retries": 0}
            pending[remote.options(**options).remote(cell, str(layout.root), locator, deadline)] = cell
            bar.update("start", cell.cell_id)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                cell = pending.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # noqa: BLE001  (a worker that died: recorded like any failure)
                    yield {"cell_id": cell.cell_id, "status": "failed", "config": cell.config.to_dict(),
                           "error": f"{type(exc).__name__}: {exc}", "timings": {}}
    finally:
        if started_here:
            ray.shutdown()


def _default_gpus(device: str) -> float:
    """One GPU for a cell on cuda; for `auto`, one where torch sees a GPU here."""
    if device == "auto":
        import torch

        return 1.0 if torch.cuda.is_available() else 0.0
    return 1.0 if device.startswith("cuda") else 0.0
