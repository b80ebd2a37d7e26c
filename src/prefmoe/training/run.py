"""train_reward_model / load_reward_model: a whole training run, into and out of a run directory, in one call."""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from prefmoe import __version__
from prefmoe.checkpoint import checkpoint_exists, load_checkpoint
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.locate import load_dataset
from prefmoe.device import resolve_device
from prefmoe.errors import PrefMoEError
from prefmoe.models.base import MODELS, RewardModel
from prefmoe.models.config import ModelConfig, model_preset
from prefmoe.models.registry import build_model, check_model
from prefmoe.prefs.pool import PreferencePool
from prefmoe.training.batches import SegmentBank
from prefmoe.training.config import TrainConfig, train_preset
from prefmoe.training.membership_em import membership_hooks
from prefmoe.training.rime import RimeConfig, label_filter_hooks, model_train_config
from prefmoe.training.run_dir import RunDir
from prefmoe.training.scalar_log import WandbRun, open_scalar_writer
from prefmoe.training.trainer import Trainer, TrainerHook


@dataclass
class RunResult:
    path: Path
    config: dict[str, Any]  # the resolved config.json
    summary: dict[str, Any]  # summary.json
    model: RewardModel  # the best-on-validation model, in eval mode
    resumed: bool  # continued an interrupted run
    already_finished: bool  # the run directory held a finished run; nothing was trained

    def __repr__(self) -> str:
        """Path, model and the summary's key numbers (the dataclass repr would print the whole module)."""
        s = self.summary
        state = "already finished" if self.already_finished else "resumed" if self.resumed else "trained"
        loss, acc, params = s.get("best_val_loss"), s.get("best_val_accuracy"), s.get("n_parameters")
        size = f"; {params:,} parameters" if isinstance(params, int) else ""
        return (f"RunResult({self.path}: {self.config.get('model')} {state}, {s.get('epochs_completed')} epochs, "
                f"best epoch {s.get('best_epoch')}: val loss {'-' if loss is None else f'{loss:.4f}'}, val accuracy "
                f"{'-' if acc is None else f'{acc:.4f}'}{size})")


def pool_fingerprint(pool: PreferencePool) -> str:
    """A content hash of the pairs and labels a run trains on."""
    h = hashlib.sha256(f"segment_len:{int(pool.segment_len)}".encode())
    for name in ("start0", "start1", "label", "pair_id"):
        arr = getattr(pool, name)
        if arr is not None:
            arr = np.ascontiguousarray(arr)
            h.update(f"{name}:{arr.dtype.str}:{arr.shape}".encode())
            h.update(arr.tobytes())
    return h.hexdigest()[:16]


def open_inputs(dataset: OfflineDataset | str | os.PathLike[str], pool: PreferencePool | str | os.PathLike[str]
                ) -> tuple[OfflineDataset, PreferencePool]:
    """Load a dataset and a pool given as objects or paths, and check the pool indexes the dataset."""
    ds = dataset if isinstance(dataset, OfflineDataset) else load_dataset(dataset)
    if isinstance(pool, PreferencePool):
        pool.validate(ds)
        return ds, pool
    return ds, PreferencePool.load(pool, ds)


POOL_FIELDS = ("max_timestep", "annotators")
"""ModelConfig fields that `resolve_configs` takes from the pool (its segment length, its annotators)."""
SETTINGS = ("model_config", "train_config", "label_filter_config")
"""The parts of a reward-model run's config.json that the presets decide."""


def preset_configs(model: str, preset: str, model_overrides: dict[str, Any] | None = None,
                   train_overrides: dict[str, Any] | None = None) -> tuple[ModelConfig, TrainConfig]:
    """The preset's configs, the model class's defaults on them, then the overrides; the pool's fields
    (`POOL_FIELDS`) are left at the preset's values (`resolve_configs` sets them).

    A model class may carry `train_defaults` (TrainConfig fields it needs, e.g. an ensemble's optimizer) and
    `model_defaults` (ModelConfig fields, e.g. a router variant's); they replace the preset's values and the user's
    overrides replace them.
    """
    check_model(model)
    mcfg = model_preset(preset).replace(**MODELS[model].model_defaults).replace(**(model_overrides or {}))
    return mcfg, model_train_config(MODELS[model], train_preset(preset), train_overrides)


def resolve_configs(model: str, preset: str, pool: PreferencePool, model_overrides: dict[str, Any] | None,
                    train_overrides: dict[str, Any] | None) -> tuple[ModelConfig, TrainConfig]:
    """`preset_configs`, with the model's window (max_timestep) defaulting to the pool's segments, and an
    annotator-aware model's membership table (annotators) to the pool's distinct annotators."""
    check_model(model)
    from_pool: dict[str, Any] = {"max_timestep": int(pool.segment_len)}
    if MODELS[model].uses_annotators:
        from_pool["annotators"] = n_annotators(pool)
    mcfg, tcfg = preset_configs(model, preset, {**from_pool, **(model_overrides or {})}, train_overrides)
    if mcfg.max_timestep < int(pool.segment_len):
        raise PrefMoEError(f"max_timestep {mcfg.max_timestep} is shorter than the pool's {pool.segment_len}-step "
                           f"segments ({pool.source})")
    return mcfg, tcfg


def label_filter_config(model: str, filter_overrides: dict[str, Any] | None = None) -> RimeConfig | None:
    """The label filter's settings for a model that has one (RIME's: `label_filter = "rime"`), else None."""
    check_model(model)
    if MODELS[model].label_filter is None:
        return None
    return RimeConfig().replace(**(filter_overrides or {}))


def run_settings(config: dict[str, Any]) -> dict[str, Any]:
    """The `SETTINGS` of a reward-model run's config.json without the pool's fields (`POOL_FIELDS`): what the
    presets and overrides decided, comparable across pools (`experiments.sweep.stale_settings` compares them)."""
    settings = {k: dict(config[k]) for k in SETTINGS if isinstance(config.get(k), dict)}
    for name in POOL_FIELDS:
        settings.get("model_config", {}).pop(name, None)
    return settings


def preset_settings(model: str, preset: str, model_overrides: dict[str, Any] | None = None,
                    train_overrides: dict[str, Any] | None = None,
                    filter_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """`run_settings` of the run `train_reward_model` would make with these arguments under the current presets."""
    mcfg, tcfg = preset_configs(model, preset, model_overrides, train_overrides)
    config: dict[str, Any] = {"model_config": mcfg.to_dict(), "train_config": tcfg.to_dict()}
    filter_config = label_filter_config(model, filter_overrides)
    if filter_config is not None:
        config["label_filter_config"] = filter_config.to_dict()
    return run_settings(config)


def n_annotators(pool: PreferencePool) -> int:
    """The number of distinct known annotator ids of `pool`'s labels."""
    ids = pool.annotators()
    return int(np.unique(ids[ids >= 0]).size)


def train_reward_model(dataset: OfflineDataset | str | os.PathLike[str], pool: PreferencePool | str | os.PathLike[str],
                       model: str = "prefmoe", preset: str = "cpu", out: str | os.PathLike[str] = "runs/reward",
                       seed: int = 0, model_overrides: dict[str, Any] | None = None,
                       train_overrides: dict[str, Any] | None = None, device: str = "auto", progress: bool = False,
                       hooks: tuple[TrainerHook, ...] = (), tensorboard: bool = False,
                       filter_overrides: dict[str, Any] | None = None, wandb: WandbRun | None = None) -> RunResult:
    """Train reward model `model` on `pool` into run directory `out`; rerunning resumes or returns the finished run
    (a finished run whose checkpoints are gone, as in a results folder that keeps only small files, trains again).

    `model_overrides` / `train_overrides` replace ModelConfig / TrainConfig fields of the preset, e.g.
    {"experts": 2} or {"epochs": 10}. `tensorboard` also logs every epoch's metrics to `out/tensorboard`, `wandb`
    to that W&B run (prefmoe.training.scalar_log).
    """
    filter_config = label_filter_config(model, filter_overrides)
    if filter_overrides and filter_config is None:  # settings that would be silently ignored
        raise PrefMoEError(f"RIME label-filter settings ({', '.join(f'rime_{k}' for k in sorted(filter_overrides))}) "
                           f"apply only to a model with a label filter (rime); {model} has none")
    ds, pl = open_inputs(dataset, pool)
    _, tcfg = resolve_configs(model, preset, pl, model_overrides, train_overrides)
    train_pool, val_pool = pl.split(tcfg.val_fraction, seed)
    # the membership table holds the training labels' annotators; those seen only in validation are unseen
    mcfg, _ = resolve_configs(model, preset, train_pool, model_overrides, train_overrides)
    dev = resolve_device(device)
    if train_pool.n_labels == 0 or val_pool.n_labels == 0:
        raise PrefMoEError(f"{pl.source}: {pl.n_labels} labels are too few to hold out a validation split")
    config = {
        "model": model,
        "preset": preset,
        "model_config": mcfg.to_dict(),
        "train_config": tcfg.to_dict(),
        "dataset": str(ds.source),
        "dataset_fingerprint": ds.fingerprint(),
        "obs_dim": ds.obs_dim,
        "act_dim": ds.act_dim,
        "pool": str(pl.source),
        "pool_fingerprint": pool_fingerprint(pl),
        "segment_len": int(pl.segment_len),
        "n_labels": {"train": train_pool.n_labels, "val": val_pool.n_labels},
        "seed": seed,
        "threads": torch.get_num_threads(),
        "device": str(dev),
        "prefmoe_version": __version__,
    }
    if filter_config is not None:
        config["label_filter_config"] = filter_config.to_dict()
    run = RunDir(out)
    if run.config_path.exists():
        run.check_same_run(config)
        if run.is_finished() and run.has_best():
            net, _ = load_reward_model(run.path, device=str(dev))
            return RunResult(run.path, run.read_config(), run.read_summary(), net, False, True)
        if run.is_finished():  # its small files without its weights (a clone of a results folder): train again
            run.summary_path.unlink()  # from the start (a `last` alone is the finished state) with the same seed
            shutil.rmtree(run.last_path.parent, ignore_errors=True)
    run.write_config(config)

    torch.manual_seed(seed)
    net = build_model(model, mcfg, ds.obs_dim, ds.act_dim)
    net.fit_normalizer(ds.observations)
    net.fit_annotators(train_pool.annotators())  # the annotator index map, kept in the state dict
    net.to(dev)
    # A model that asks for a label filter (RIME's ensemble: `label_filter = "rime"`) gets its per-epoch hook.
    # An annotator-aware model with `membership_em_start` gets its EM hook.
    hooks = (*hooks, *label_filter_hooks(net, train_pool, config=filter_config, given=tuple(hooks)),
             *membership_hooks(net, given=tuple(hooks)))
    writer = open_scalar_writer(run.path, tensorboard, wandb)
    trainer = Trainer(
        net, tcfg, SegmentBank(ds, train_pool, dev), torch.as_tensor(train_pool.label),
        SegmentBank(ds, val_pool, dev), torch.as_tensor(val_pool.label), seed=seed, run=run, hooks=hooks,
        progress=progress, tensorboard=writer,
    )
    resumed = trainer.resume()
    try:
        summary = trainer.fit()
    finally:
        if writer is not None:
            writer.close()
    best, _ = load_reward_model(run.path, device=str(dev))
    return RunResult(run.path, config, summary, best, resumed, False)


def load_reward_model(run_dir: str | os.PathLike[str], checkpoint: str = "best", device: str = "cpu",
                      dataset: OfflineDataset | None = None) -> tuple[RewardModel, dict[str, Any]]:
    """(model in eval mode, resolved config) from a run directory's `best` (or `last`) checkpoint; no pickle.

    Given `dataset`, the run must have trained on it (same fingerprint and observation size): its metrics on
    another dataset's pool would say nothing about the run."""
    run = RunDir(run_dir)
    config = run.read_config()
    if not isinstance(config.get("model_config"), dict):
        raise PrefMoEError(f"{run.path}: not a reward-model run ({run.config_path.name} names no reward model; a "
                           "policy run is evaluated with `prefmoe policy eval`)")
    if dataset is not None and dataset.fingerprint() != config.get("dataset_fingerprint"):
        raise PrefMoEError(f"{dataset.source}: not the dataset run {run.path} trained on (fingerprint "
                           f"{dataset.fingerprint()}, the run's {config.get('dataset_fingerprint')})")
    if dataset is not None and dataset.obs_dim != config.get("obs_dim"):
        raise PrefMoEError(f"{run.config_path}: obs_dim is {config.get('obs_dim')!r}, but the dataset the run "
                           f"trained on ({dataset.source}) has {dataset.obs_dim}; the file was altered")
    path = run.checkpoint_path(checkpoint)
    if not checkpoint_exists(path):
        raise PrefMoEError(f"{run.path}: no {checkpoint} checkpoint yet (has training run one epoch?)")
    state, _ = load_checkpoint(path)
    try:
        net = build_model(config["model"], ModelConfig.from_dict(config["model_config"]), int(config["obs_dim"]),
                          int(config["act_dim"]))
        net.load_state_dict(state["model"])
    # ValueError: int() of a size that is no number; OverflowError: an infinite size, or one past 2**63
    except (KeyError, TypeError, ValueError, RuntimeError, OverflowError) as exc:
        raise PrefMoEError(f"{run.config_path}: does not match its checkpoint ({str(exc).splitlines()[0][:120]})"
                           ) from None
    net.to(resolve_device(device)).eval()
    return net, config

