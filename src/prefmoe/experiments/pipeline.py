"""The whole offline PbRL pipeline for one cell: dataset -> preference pool -> reward model -> relabel -> IQL -> eval.

Every stage writes its output into the run folder (atomically) and is skipped when that output is already there
and loads (checksums and all), so a killed run resumes at the stage it was in (the reward trainer and IQL also
resume inside their stage), and a truncated or corrupt output is redone instead of reused. The pool is simulated
from a fixed pool seed: the run seed varies the reward model and the policy, never the labels.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch

from prefmoe import __version__
from prefmoe.atomic import read_json, write_json
from prefmoe.checkpoint import checkpoint_digest, load_checkpoint
from prefmoe.config_base import ConfigDict
from prefmoe.data.build_metaworld import build_metaworld
from prefmoe.data.build_metaworld import default_config as metaworld_config
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.locate import DataLocator, cache_path, load_dataset
from prefmoe.data.summary import summarize
from prefmoe.envs.tasks import METAWORLD, TaskSpec, get_task
from prefmoe.errors import OutputsStale, PrefMoEError
from prefmoe.experiments.cell_lock import held_lock
from prefmoe.models.registry import default_readout, default_reward, model_names, reward_name_problem
from prefmoe.prefs.corruption import flip_labels
from prefmoe.prefs.crowd import ASSIGNMENTS, crowd_config, simulate_pool, subsample
from prefmoe.prefs.crowd import PRESETS as CROWD_PRESETS
from prefmoe.prefs.pool import PreferencePool
from prefmoe.prefs.sampling import SEGMENT_LEN_PRESETS
from prefmoe.prefs.stats import pool_stats
from prefmoe.relabel.relabel import READOUTS, config_hash, relabel_dataset
from prefmoe.result_dict import ResultDict
from prefmoe.rl.config import PRESETS as IQL_PRESETS
from prefmoe.rl.config import IQLConfig, preset_config, resolve_config
from prefmoe.rl.policy_run import POLICY, RESULT, PolicyRunDir, run_status, train_policy
from prefmoe.rl.policy_run import resume_point as policy_resume_point
from prefmoe.run_folder import RunFolder, setting_changes
from prefmoe.training.metrics import evaluate_reward_model
from prefmoe.training.run import pool_fingerprint, preset_settings, run_settings, train_reward_model
from prefmoe.training.run_dir import RunDir
from prefmoe.training.scalar_log import WandbRun

ORACLE = "oracle"  # IQL on the dataset's true reward
ZERO = "zero"  # IQL on a constant reward: what the data's terminals and the behaviour teach without any reward
BC = "bc"  # behaviour cloning: no reward at all
REFERENCE_METHODS = (ORACLE, ZERO, BC)
REWARD_DIR, POLICY_DIR = "reward", "policy"  # the reward-model run and the policy run inside a pipeline folder
REWARD_METRICS = "reward_metrics.json"  # the trained reward model's evaluation, beside its run folder
STAGES = ("pool", "reward", "relabel", "policy")
"""The stages of a pipeline run, in order (stages.json records the finished ones)."""


@dataclass(frozen=True)
class PipelineConfig(ConfigDict):
    """One cell of an experiment: a task, a reward model (or a reference method), a budget and a seed."""

    task: str = "button-press"
    """Registry name of the task."""
    model: str = "prefmoe"
    """A reward model name (`prefmoe reward train --help` lists them), `oracle` (true reward), `zero` (a constant 0
    on every transition: the control a learned reward must beat, since IQL still stops at the data's terminals, which
    on AntMaze mark the goal) or `bc`."""
    preset: str = "cpu"
    """Budget of every stage: `smoke`, `cpu` or `paper` (reward model, segment length and IQL schedule)."""
    seed: int = 0
    """Seed of the reward model and the policy."""
    pool_seed: int = 0
    """Seed of the simulated crowd (pairs, annotators, labels); fixed across seeds."""
    crowd: str = "mixed"
    """Simulated-crowd preset (see `prefmoe labels simulate --help`)."""
    annotators: int | None = None
    """Crowd size; None: 10 on MetaWorld, 100 elsewhere (the paper's pools)."""
    pairs: int = 2000
    """Labeled pairs in the simulated pool."""
    segment_len: int | None = None
    """Segment length of the pool; None: the preset's (paper 200, MetaWorld 100; cpu 50; smoke 20)."""
    assignment: str = "random"
    """How pairs are assigned to annotators: `random`, `by-content` or `by-feature`."""
    flip_rate: float = 0.0
    """Extra label flips on non-tie labels (the noise ablation), seeded by the pool seed."""
    subsample: int | None = None
    """Relabel the same pairs by the crowd's first N annotators (the annotator-pool ablation)."""
    experts: int | None = None
    """PrefMoE's K; None: the model preset's."""
    balance_coef: float | None = None
    """PrefMoE's load-balance lambda; None: the model preset's."""
    reward_epochs: int | None = None
    """Override of the reward training epochs."""
    policy_steps: int | None = None
    """Override of the IQL / BC update count."""
    stage: str = "all"
    """`all`, or `reward` to stop after the reward model's metrics."""
    device: str = "auto"
    """`auto` (cuda where torch sees a GPU), `cpu` or `cuda`."""
    threads: int | None = None
    """torch threads; None: torch's default. Recorded because results depend on it."""
    labels: str | None = None
    """A pool file to use instead of the simulated crowd."""
    dataset: str | None = None
    """A dataset path to use instead of the task's (found or built) dataset."""
    relabel_stride: int = 1
    """Relabel stride: 1 (exact sliding window, the default); S > 1 gives each window's last S rewards, and S = the
    segment length tiles episodes into training-like segments (`prefmoe relabel --stride`)."""

    readout: str | None = None
    """How a sequence model's window outputs become per-step rewards: `last`, `tiled`, `window`, `window-full` or
    `covering` (see prefmoe.relabel.relabel; Markovian models ignore it). Unset: the model's own (its class's
    `default_readout`); the cell id and the record name the readout that was used either way."""

    relabel_reward: str | None = None
    """Which reward of a model that holds several relabels the data (prefmoe-annotator: `population`, `majority`,
    `expert-k`; `prefmoe relabel --reward`). Unset: the model's default (its class's `default_reward`), which a
    cell naming it runs the same as."""

    # added after 0.1.0, with the value every earlier run used: earlier cell ids and run folders stay valid
    later_fields: ClassVar[dict[str, Any]] = {"relabel_stride": 1, "readout": "last", "relabel_reward": None}
    post_reward_fields: ClassVar[tuple[str, ...]] = ("stage", "readout", "relabel_stride", "policy_steps",
                                                     "relabel_reward")
    """Fields that act after the reward model's metrics: cells differing only in them share one reward model."""
    relabel_fields: ClassVar[tuple[str, ...]] = ("readout", "relabel_stride", "relabel_reward")
    """How a cell relabels (later fields that act after the reward model). A cell that stops at the reward model
    relabels nothing: its config and id leave them out (`to_dict`) and its labels name none of them."""

    choices: ClassVar[dict[str, Any]] = {"model": lambda: [*model_names(), *REFERENCE_METHODS],
                                         "preset": IQL_PRESETS, "crowd": CROWD_PRESETS,
                                         "assignment": ASSIGNMENTS, "stage": ("all", "reward"), "readout": READOUTS}

    @property
    def relabel_readout(self) -> str:
        """The readout the relabel uses: `readout`, else the registered model's default (`default_readout`; `last`
        for a reference method, which no model registers, and for an unknown name, which its own check reports)."""
        if self.readout is not None:
            return self.readout
        return default_readout(self.model) if self.model in model_names() else "last"

    def to_dict(self) -> dict[str, Any]:
        """The fields, the readout resolved (`relabel_readout`): a cell that leaves it to the model and one that
        names the same readout are the same run, with the same id. A cell that stops at the reward model
        (`stage` reward) relabels nothing, so how it would relabel (`relabel_fields`) is not part of it: its id
        stays when a model's default readout changes."""
        values = super().to_dict()
        values.pop("readout", None)
        if self.stage == "reward":
            for name in self.relabel_fields:
                values.pop(name, None)
            return values
        if self.relabel_reward is not None and self.model in model_names() \
                and self.relabel_reward == default_reward(self.model):
            values.pop("relabel_reward")  # the default named: the same run as the default left unset
        readout = self.relabel_readout
        return values if readout == self.later_fields["readout"] else {**values, "readout": readout}

    def replace(self, **overrides: Any) -> PipelineConfig:
        """A copy with the non-None overrides applied, over every field as set rather than over `to_dict`: a readout
        left to the model stays so (the new model's default, not the old one's), and a stage=reward config keeps
        its relabel fields (`replace(stage="all")` relabels as it was set to)."""
        return self.from_dict({**dataclasses.asdict(self), **{k: v for k, v in overrides.items() if v is not None}})

    def validate(self) -> None:
        get_task(self.task)
        for name in ("pairs", "relabel_stride"):
            self.require(getattr(self, name) >= 1, name, "at least 1")
        for name in ("annotators", "segment_len", "subsample", "experts", "reward_epochs", "policy_steps", "threads"):
            value = getattr(self, name)
            self.require(value is None or value >= 1, name, "at least 1 (or None)")
        self.require(self.balance_coef is None or self.balance_coef >= 0, "balance_coef", "at least 0 (or None)")
        self.require(0.0 <= self.flip_rate <= 1.0, "flip_rate", "in [0, 1]")
        self.require(self.relabel_stride == 1 or self.relabel_readout == "last", "relabel_stride",
                     "1 with this readout: a stride applies to the `last` readout only")
        if self.relabel_reward is not None and self.model in model_names():  # (an unknown model: its own check)
            problem = reward_name_problem(self.model, self.relabel_reward, self.experts)
            self.require(problem is None, "relabel_reward", f"unset or a reward {self.model} holds ({problem})")

    def task_spec(self) -> TaskSpec:
        """The registry's entry for `task`."""
        return get_task(self.task)

    def reward_config(self) -> dict[str, Any]:
        """The fields that decide the pool and the reward model (everything but `post_reward_fields`)."""
        return {k: v for k, v in self.to_dict().items() if k not in self.post_reward_fields}

    def pool_segment_len(self, task: TaskSpec) -> int:
        if self.segment_len is not None:
            return self.segment_len
        if self.preset == "paper" and task.domain == METAWORLD:
            return 100
        return SEGMENT_LEN_PRESETS[self.preset]

    def crowd_size(self, task: TaskSpec) -> int:
        return self.annotators if self.annotators is not None else (10 if task.domain == METAWORLD else 100)


def find_or_build_dataset(task: TaskSpec, locator: DataLocator, explicit: str | None = None,
                          progress: bool = True) -> Path:
    """The task's dataset file: an explicit path, a file found by the locator, or a fresh build in the cache.

    A MetaWorld task built on demand uses the cache file of its preset's recipe only (`data_recipe`): a file the
    user built with other settings (`prefmoe data build door-open --random-fraction 0.25`) is never picked up.
    """
    found = find_dataset(task, locator, explicit)
    if found is not None:
        return found
    recipe = data_recipe(task)
    if recipe is None:  # nothing to build: say where it was looked for
        return locator.resolve(task.name)
    config = metaworld_config(task.name)
    out = cache_path(locator.cache_dir, task.name, recipe, 0)
    if not out.exists():
        build_metaworld(task.name, out, config, seed=0, progress=progress)
    return out


def find_dataset(task: TaskSpec, locator: DataLocator, explicit: str | None = None) -> Path | None:
    """The file `find_or_build_dataset` would use without building one; None when it would have to build it (or,
    for a task with no builder, when no file is found). An explicit path that does not exist raises."""
    if explicit is not None:
        return locator.resolve(explicit)
    recipe = data_recipe(task)
    try:
        return locator.resolve(task.name, recipe_id=recipe, seed=None if recipe is None else 0)
    except PrefMoEError:
        return None


def data_recipe(task: TaskSpec) -> str | None:
    """The recipe id of the dataset the pipeline builds for `task` on demand (MetaWorld: its preset in
    `build_metaworld.TASK_PRESETS`), or None for a task whose dataset must be found."""
    return metaworld_config(task.name).recipe_id() if task.builder == "metaworld" else None


def policy_config(config: PipelineConfig, task: TaskSpec) -> IQLConfig:
    """The IQL (BC for `bc`) config the cell's policy stage trains with under the current presets: the preset's
    values, the task's settings at that preset (`rl.config.TASK_SETTINGS`), the cell's steps, seed and device, and
    the task's fields (`rl.config.resolve_config`).

    The cell id hashes `config` only, so a preset changed later keeps the id; the sweep compares this with the
    config a record was made with (`experiments.sweep.stale_settings`)."""
    iql = preset_config(config.preset, task.name, algo="bc" if config.model == BC else "iql",
                        steps=config.policy_steps, seed=config.seed, device=config.device)
    return resolve_config(iql, task)


def reward_overrides(config: PipelineConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ModelConfig and TrainConfig overrides a cell gives its reward model (None keeps the preset's value)."""
    return {"experts": config.experts, "balance_coef": config.balance_coef}, {"epochs": config.reward_epochs}


def reward_settings(config: PipelineConfig) -> dict[str, Any] | None:
    """The settings the cell's reward model trains with under the current presets (`training.run.preset_settings`:
    model, train and label-filter configs, the pool's fields left out); None for a reference method.

    Like `policy_config`: the cell id hashes `config` only, so the sweep compares this with the settings a record
    was made with (`result.reward_settings`, `experiments.sweep.stale_settings`)."""
    if config.model in REFERENCE_METHODS:
        return None
    return preset_settings(config.model, config.preset, *reward_overrides(config))


def make_pool(config: PipelineConfig, task: TaskSpec, dataset: OfflineDataset) -> PreferencePool:
    """The cell's preference pool: a given file, or the task's default crowd at the fixed pool seed."""
    if config.labels is not None:
        pool = PreferencePool.load(config.labels, dataset)
    else:
        crowd = crowd_config(config.crowd, n_annotators=config.crowd_size(task), seed=config.pool_seed,
                             assignment=config.assignment)
        pool = simulate_pool(dataset, crowd, config.pairs, config.pool_segment_len(task), domain=task.domain,
                             preset=config.crowd)
    if config.subsample is not None:
        pool = subsample(pool, dataset, config.subsample)
    if config.flip_rate > 0:
        pool = flip_labels(pool, config.flip_rate, seed=config.pool_seed)
    return pool


T = TypeVar("T")


def free_name(target: Path) -> Path:
    """`target`, or `target-2`, `-3`, ... where it exists: where to set something aside without replacing what an
    earlier set-aside left there."""
    free, n = target, 1
    while free.exists():
        n += 1
        free = target.with_name(f"{target.name}-{n}")
    return free


def set_aside_other_data(run: RunFolder, this: dict[str, Any]) -> tuple[list[str], Path | None]:
    """(the changes from the data `run`'s config.json names to `this` (fingerprints, e.g. `dataset_fingerprint`),
    where the run's folder went). When there are changes, the folder is first moved to `<name>.stale` (a free name:
    `.stale-2` beside an earlier one): a run trained on other data is not this stage's, and it is set aside rather
    than deleted."""
    changes = setting_changes(run.read_config(), this, identity=tuple(this))
    if not changes:
        return changes, None
    aside = free_name(run.path.with_name(run.path.name + ".stale"))
    run.path.replace(aside)
    return changes, aside


class OutputsNotKept(PrefMoEError):
    """A finished stage whose large outputs are not here (checkpoints, which results folders do not commit): the
    stage runs again from the same seed, with nothing set aside."""


class Stages:
    """Runs named stages once. A stage is reused when stages.json records it, its marker file exists and `load`
    reads its outputs back (checksums included); an output that does not load is set aside as `<marker>.corrupt`
    (`OutputsStale`, one made from other inputs: `<marker>.stale`), each a free name, and the stage runs again
    (`OutputsNotKept`: runs again, nothing set aside). Timings go to stages.json; an
    unreadable stages.json leaves every stage to `load`."""

    def __init__(self, root: Path, log: Callable[[str], None]) -> None:
        self.root = root
        self.log = log
        self.path = root / "stages.json"
        self.trust_markers = False
        self.done: dict[str, Any] = {}
        if self.path.exists():
            try:
                self.done = read_json(self.path)
            except PrefMoEError as exc:
                self.log(f"[stages] {exc}: each stage's outputs are checked instead")
                self.trust_markers = True

    def run(self, name: str, marker: Path, fn: Callable[[], Any], load: Callable[[], T],
            earlier: Callable[[], float] | None = None) -> T:
        """`load()` of the stage's outputs, after running `fn` unless they are there and load. `earlier()`, asked
        before `fn` runs, gives the seconds that interrupted sessions of the stage already spent on what `fn`
        resumes (its checkpoint's training clock); they count in the stage's time."""
        if marker.exists() and (name in self.done or self.trust_markers):
            try:
                value = load()
            except OutputsNotKept as exc:
                self.log(f"[{name}] not reused: {exc}; running the stage again")
            except PrefMoEError as exc:
                suffix = ".stale" if isinstance(exc, OutputsStale) else ".corrupt"
                aside = free_name(marker.with_name(marker.name + suffix))
                marker.replace(aside)
                self.log(f"[{name}] not reused: {exc}; moved {marker.relative_to(self.root)} to {aside.name} and "
                         "running the stage again")
            else:
                self.log(f"[{name}] reused {marker.relative_to(self.root)}")
                return value
        spent = earlier() if earlier is not None else 0.0
        self.log(f"[{name}] running" + (f" (resumed after {spent:.0f} s of earlier sessions)" if spent else ""))
        t0 = time.perf_counter()
        fn()
        self.done[name] = {"seconds": round(spent + time.perf_counter() - t0, 2)}
        if spent:
            self.done[name]["earlier_sessions_s"] = round(spent, 2)
        write_json(self.path, self.done)
        self.log(f"[{name}] done in {self.done[name]['seconds']:.1f} s")
        return load()


class PipelineResult(ResultDict):
    """result.json of a pipeline run, with a one-line repr."""

    def headline(self) -> str:
        c = self["config"]
        text = f"{c['task']} {c['model']} {c['preset']} seed {c['seed']}"
        if self.get("reward"):
            text += f"; reward validation accuracy {self['reward']['val_accuracy']:.3f}"
        if self.get("eval"):
            e = self["eval"]
            text += f"; policy {e['metric']} {e['score']:.1f} over {e['episodes']} episodes"
        return text


class CellFolder(RunFolder):
    """A pipeline cell's folder (or the shared folder of its pool and reward model): the same run has the same
    settings, whichever prefmoe version wrote them."""

    ignore = frozenset({"prefmoe_version"})

    def defaults(self) -> dict[str, Any]:
        """A setting a stored config lacks means its default; a later field's, the value runs had before it."""
        return {**dataclasses.asdict(PipelineConfig()), **PipelineConfig.later_fields}


def run_pipeline(config: PipelineConfig, out: str | Path, locator: DataLocator,
                 log: Callable[[str], None] = print, progress: bool = True, tensorboard: bool = False,
                 wandb: WandbRun | None = None, reward_root: str | Path | None = None) -> PipelineResult:
    """Run (or resume) one cell into `out`; returns result.json's content.

    `log` gets a line per stage (and the policy stage's compile and evaluation lines), `progress` draws bars on
    stderr; `tensorboard` logs the reward model's and the policy's scalars to reward/tensorboard and
    policy/tensorboard, `wandb` to that W&B run under `reward/` and `policy/`. `reward_root`, when given, is the
    folder of the pool and reward model (default: `out`). Cells that differ only in `post_reward_fields` (the
    readout, say) can share one: it is held by one runner at a time (a `.lock`), the others wait, then reuse its
    finished stages.
    """
    task = config.task_spec()
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    threads = config.threads or torch.get_num_threads()
    resolved = {**config.to_dict(), "prefmoe_version": __version__, "threads": threads}
    CellFolder(root).claim(resolved)
    if config.threads:
        torch.set_num_threads(config.threads)
    stages = Stages(root, log)

    data_path = find_or_build_dataset(task, locator, config.dataset, progress=progress)
    dataset = load_dataset(data_path)
    behaviour = summarize(dataset, task)
    # the content hash too: a file replaced in place under the same path is then told apart from the one a record
    # was made from (the sweep's recipe check reads only the cache names of the files it builds)
    result = PipelineResult({"config": resolved, "dataset": {"path": str(data_path),
                                                             "fingerprint": dataset.fingerprint(),
                                                             **_behaviour(behaviour)}})

    policy_data = dataset
    if config.model == ZERO:
        policy_data = dataset.with_rewards(np.zeros(dataset.n_transitions, np.float32),
                                           {"reward": "zero: a constant 0 on every transition (the control)"})
    if config.model not in REFERENCE_METHODS:
        shared = reward_root is not None and Path(reward_root) != root
        reward_home = Path(reward_root) if shared else root
        pool_path, reward_dir = reward_home / "pool.safetensors", reward_home / REWARD_DIR
        metrics_path = reward_home / REWARD_METRICS
        with held_lock(reward_home, log) if shared else contextlib.nullcontext():
            reward_stages = stages
            if shared:
                CellFolder(reward_home).claim({**config.reward_config(), "prefmoe_version": __version__,
                                               "threads": threads})
                reward_stages = Stages(reward_home, log)
            pool = reward_stages.run("pool", pool_path, lambda: make_pool(config, task, dataset).save(pool_path),
                                     load=lambda: PreferencePool.load(pool_path, dataset))
            result["pool"] = {k: v for k, v in pool_stats(pool).items()
                              if k in ("n_pairs", "n_annotators", "tie_rate", "gt_agreement", "bayes_ceiling",
                                       "bayes_ceiling_n")}
            model_overrides, train_overrides = reward_overrides(config)

            def reward_stage() -> None:
                run = train_reward_model(dataset, pool, model=config.model, preset=config.preset, out=reward_dir,
                                         seed=config.seed, model_overrides=model_overrides,
                                         train_overrides=train_overrides, device=config.device, progress=progress,
                                         tensorboard=tensorboard,
                                         wandb=None if wandb is None else wandb.scoped("reward/"))
                write_json(metrics_path, evaluate_reward_model(run.model, run.config, dataset, pool))

            def reward_outputs() -> dict[str, Any]:
                run = RunDir(reward_dir)
                this = {"dataset_fingerprint": dataset.fingerprint(), "pool_fingerprint": pool_fingerprint(pool)}
                changes, aside = set_aside_other_data(run, this)
                if aside is not None:  # a dataset replaced in place: the pool was rebuilt, its model is not this one
                    raise OutputsStale(f"{reward_dir}: trained on other data ({'; '.join(changes)}); set aside as "
                                       f"{aside.name}, training again")
                if not run.has_best():
                    raise OutputsNotKept(f"{reward_dir}: no checkpoint (its small files only, as a results folder "
                                         "keeps them)")
                run.load_best()  # the checkpoint relabel reads: it must verify too
                return read_json(metrics_path)

            result["reward"] = reward_stages.run("reward", metrics_path, reward_stage, load=reward_outputs,
                                                 earlier=RunDir(reward_dir).trained_seconds)
            # what the reward model trained with: a later preset change makes the record stale
            reward_run = RunDir(reward_dir).read_config()
            result["reward_settings"] = run_settings(reward_run)
            if shared:
                stages.done.update({f"shared {k}": v for k, v in reward_stages.done.items()})
        if config.stage == "reward":
            result["stages"] = stages.done  # the sweep's records carry it: `--list` estimates from it
            write_json(root / "result.json", result)
            return result
        relabeled = root / "relabeled.hdf5"

        def relabel_stage() -> None:
            from prefmoe.training.run import load_reward_model

            weights = checkpoint_digest(RunDir(reward_dir).best_path)  # before loading: the weights it relabels with
            model, model_config = load_reward_model(reward_dir, device=config.device)
            if config.relabel_reward is not None:
                model.choose_reward(config.relabel_reward)
            save_hdf5(relabel_dataset(model, model_config, dataset, run_dir=reward_dir,
                                      stride=config.relabel_stride, readout=config.relabel_readout,
                                      checkpoint_sha256=weights), relabeled)

        def relabel_outputs() -> OfflineDataset:
            data = load_dataset(relabeled)
            made = data.metadata.get("relabel", {})
            if made.get("config_hash") != config_hash(reward_run):
                raise OutputsStale(f"{relabeled}: relabeled by reward model {made.get('config_hash')}, not by the "
                                   f"one in {reward_dir} ({config_hash(reward_run)})")
            # the same run trained again (its checkpoints not kept) has the same config and other weights
            weights, used = checkpoint_digest(RunDir(reward_dir).best_path), made.get("checkpoint_sha256")
            if used is None:
                raise OutputsStale(f"{relabeled}: made before relabeled files named the checkpoint they read, so "
                                   f"it may not be from {reward_dir}'s best ({weights[:16]})")
            if used != weights:
                raise OutputsStale(f"{relabeled}: relabeled from checkpoint {str(used)[:16]}, not from "
                                   f"{reward_dir}'s best ({weights[:16]}): the model trained again")
            return data

        policy_data = stages.run("relabel", relabeled, relabel_stage, load=relabel_outputs)
        result["relabel"] = policy_data.metadata.get("relabel", {}).get("fidelity")

    iql = policy_config(config, task)
    result["policy_config"] = iql.to_dict()  # what the policy trained with: a later preset change makes it stale
    policy_dir = root / POLICY_DIR

    def policy_outputs() -> dict[str, Any]:
        load_checkpoint(policy_dir / POLICY)
        return read_json(policy_dir / RESULT)

    # a policy run on other data: the reward model trained again (its checkpoints were not kept) to other weights,
    # on another machine, and relabeled the dataset anew; checked first, so its time does not count as this stage's
    policy_run = PolicyRunDir(policy_dir)
    if policy_run.config_path.exists():
        changes, aside = set_aside_other_data(policy_run, {"dataset_fingerprint": policy_data.fingerprint()})
        if aside is not None:
            log(f"[policy] {policy_dir}: a run on other data ({'; '.join(changes)}); set aside as {aside.name}, "
                "training from the start")
    result["eval"] = stages.run(
        "policy", policy_dir / RESULT,
        lambda: train_policy(policy_data, policy_dir, iql, task=task, progress=progress, log=log,
                             tensorboard=tensorboard, wandb=None if wandb is None else wandb.scoped("policy/")),
        load=policy_outputs, earlier=lambda: float(run_status(policy_dir).get("wall_s", 0.0)))
    result["stages"] = stages.done
    write_json(root / "result.json", result)
    return result


def resume_point(out: str | Path) -> str:
    """Where rerunning the pipeline into `out` starts, in words: the stages it keeps and where the next resumes."""
    root = Path(out)
    try:
        done = read_json(root / "stages.json") if (root / "stages.json").exists() else {}
    except PrefMoEError:  # unreadable: the rerun checks each stage's outputs instead
        done = {}
    kept = [name for name in STAGES if name in done]
    text = f"the finished stages ({', '.join(kept)}) are kept" if kept else "no stage had finished"
    if "reward" not in done and (root / REWARD_DIR / "config.json").exists():
        return f"{text}; the reward model resumes from {RunDir(root / REWARD_DIR).resume_point()}"
    if "policy" not in done and (root / POLICY_DIR / "config.json").exists():
        return f"{text}; the policy resumes from {policy_resume_point(root / POLICY_DIR)}"
    return text


def _behaviour(summary: dict[str, Any]) -> dict[str, Any]:
    keys = ("n_transitions", "n_episodes", "return_mean", "success_rate", "normalized_score_mean")
    return {k: summary[k] for k in keys if k in summary}
