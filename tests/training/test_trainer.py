from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from prefmoe.device import resolve_device
from prefmoe.errors import PrefMoEError
from prefmoe.models.config import model_preset
from prefmoe.models.mr import MR
from prefmoe.training.batches import SegmentBank
from prefmoe.training.config import TRAIN_PRESETS, TrainConfig
from prefmoe.training.loss import bradley_terry_loss
from prefmoe.training.run import load_reward_model, train_reward_model
from prefmoe.training.run_dir import RunDir
from prefmoe.training.trainer import Trainer, TrainerHook, evaluate_pairs, lr_at
from tests.conftest import make_dataset
from tests.training.interrupt import Interrupt
from tests.training.planted import action_sum_pool

EPOCHS = 4


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture
def data():
    ds = make_dataset(n_episodes=8, length=40)
    return ds, action_sum_pool(ds, n_pairs=200, seg=10)


def _train(data, out: Path, model: str = "pt", seed: int = 0, hooks=(), **train):
    ds, pool = data
    return train_reward_model(ds, pool, model=model, preset="smoke", out=out, seed=seed, device="cpu", hooks=hooks,
                              train_overrides={"epochs": EPOCHS, "lr": 1e-3, **train})


def _learning_metrics(run_dir: Path) -> list[dict[str, float]]:
    return [{k: v for k, v in row.items() if not k.startswith("charts/")} for row in RunDir(run_dir).read_metrics()]


def test_an_interrupted_run_resumes_to_the_same_metrics_and_weights_as_an_uninterrupted_one(data, tmp_path) -> None:
    full = _train(data, tmp_path / "full")
    with pytest.raises(KeyboardInterrupt):
        _train(data, tmp_path / "cut", hooks=(Interrupt(2),))
    assert len(RunDir(tmp_path / "cut").read_metrics()) == 1  # the interrupted epoch's row is not written
    assert not RunDir(tmp_path / "cut").is_finished()
    spent = RunDir(tmp_path / "cut").trained_seconds()  # what the first session cost, up to its checkpoint
    assert spent == pytest.approx(RunDir(tmp_path / "cut").read_metrics()[0]["charts/epoch_s"]) and spent > 0
    assert RunDir(tmp_path / "full").trained_seconds() > 0 and RunDir(tmp_path / "new").trained_seconds() == 0
    resumed = _train(data, tmp_path / "cut")
    assert resumed.resumed and resumed.summary["train_wall_s"] > spent
    assert _learning_metrics(tmp_path / "cut") == _learning_metrics(tmp_path / "full")
    assert len(_learning_metrics(tmp_path / "full")) == EPOCHS
    for (name, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        assert torch.equal(a, b), name


def test_a_run_killed_before_its_first_checkpoint_starts_over_without_duplicate_rows(data, tmp_path) -> None:
    _train(data, tmp_path / "full", checkpoint_every=3)
    with pytest.raises(KeyboardInterrupt):
        _train(data, tmp_path / "cut", hooks=(Interrupt(2),), checkpoint_every=3)
    assert not RunDir(tmp_path / "cut").has_last()
    assert not _train(data, tmp_path / "cut", checkpoint_every=3).resumed
    assert _learning_metrics(tmp_path / "cut") == _learning_metrics(tmp_path / "full")


def test_training_is_deterministic_for_a_seed_and_differs_across_seeds(data, tmp_path) -> None:
    _train(data, tmp_path / "a", seed=3)
    _train(data, tmp_path / "b", seed=3)
    _train(data, tmp_path / "c", seed=4)
    assert _learning_metrics(tmp_path / "a") == _learning_metrics(tmp_path / "b")
    assert [r["val/loss"] for r in _learning_metrics(tmp_path / "a")] != [
        r["val/loss"] for r in _learning_metrics(tmp_path / "c")]


def test_the_best_checkpoint_is_the_epoch_with_the_lowest_validation_loss(tmp_path) -> None:
    ds = make_dataset(n_episodes=8, length=40)
    pool = action_sum_pool(ds, n_pairs=200, seg=10, noise=0.3)  # noisy labels: MR overfits, val loss turns up
    run = _train((ds, pool), tmp_path / "run", model="mr", lr=3e-3, epochs=10)
    rows = RunDir(run.path).read_metrics()
    losses = [r["val/loss"] for r in rows]
    best_epoch = int(rows[int(np.argmin(losses))]["epoch"])
    assert best_epoch < 10  # otherwise the test could not tell best from last
    _, meta = RunDir(run.path).load_best()
    assert meta["epoch"] == best_epoch == run.summary["best_epoch"]
    _, val = pool.split(0.1, 0)
    again = evaluate_pairs(run.model, SegmentBank(ds, val), torch.as_tensor(val.label))
    assert again.loss == pytest.approx(min(losses), rel=1e-5)


def test_the_run_directory_describes_the_run(data, tmp_path) -> None:
    run = _train(data, tmp_path / "run")
    files = {p.relative_to(run.path).as_posix() for p in run.path.rglob("*") if p.is_file()}
    assert {"config.json", "metrics.csv", "summary.json", "checkpoints/last.safetensors", "checkpoints/last.json",
            "checkpoints/best.safetensors", "checkpoints/best.json"} <= files
    config = json.loads((run.path / "config.json").read_text())
    ds, pool = data
    assert config["model"] == "pt" and config["seed"] == 0 and config["device"] == "cpu"
    assert config["dataset_fingerprint"] == ds.fingerprint()
    assert config["model_config"]["max_timestep"] == pool.segment_len
    assert config["train_config"]["epochs"] == EPOCHS and config["threads"] == 1
    assert config["n_labels"] == {"train": 180, "val": 20}
    header = (run.path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"epoch", "train/loss", "val/loss", "val/accuracy", "charts/pairs_per_s", "charts/lr"} <= set(header)
    summary = json.loads((run.path / "summary.json").read_text())
    assert summary["finished"] and summary["epochs_completed"] == EPOCHS


def test_rerunning_a_finished_run_trains_nothing_and_a_different_seed_is_refused(data, tmp_path) -> None:
    _train(data, tmp_path / "run")
    mtime = (tmp_path / "run" / "checkpoints" / "last.safetensors").stat().st_mtime_ns
    again = _train(data, tmp_path / "run")
    assert again.already_finished
    assert (tmp_path / "run" / "checkpoints" / "last.safetensors").stat().st_mtime_ns == mtime
    with pytest.raises(PrefMoEError, match="seed 0 -> 1"):
        _train(data, tmp_path / "run", seed=1)
    with pytest.raises(PrefMoEError, match="train_config.epochs 4 -> 5"):
        _train(data, tmp_path / "run", epochs=5)


def test_a_finished_run_without_its_checkpoints_trains_again_to_the_same_numbers(data, tmp_path) -> None:
    first = _train(data, tmp_path / "run")
    before = [row["val/loss"] for row in RunDir(first.path).read_metrics()]
    shutil.rmtree(tmp_path / "run" / "checkpoints")  # a results folder keeps config, metrics and summary only
    again = _train(data, tmp_path / "run")
    assert not again.already_finished and RunDir(again.path).has_best()
    assert again.summary["best_val_loss"] == first.summary["best_val_loss"]
    assert [row["val/loss"] for row in RunDir(again.path).read_metrics()] == before  # rows replaced, not appended
    for suffix in (".safetensors", ".json"):  # only `last` kept: it is the finished state, not a start
        RunDir(again.path).best_path.with_suffix(suffix).unlink()
    third = _train(data, tmp_path / "run")
    assert RunDir(third.path).has_best() and third.summary["best_val_loss"] == first.summary["best_val_loss"]


def test_early_stopping_ends_the_run_after_patience_epochs_without_improvement(tmp_path) -> None:
    ds = make_dataset(n_episodes=8, length=40)
    pool = action_sum_pool(ds, n_pairs=200, seg=10, noise=0.5)  # labels are coin flips: val loss soon rises
    run = train_reward_model(ds, pool, model="mr", preset="smoke", out=tmp_path / "run", device="cpu",
                             train_overrides={"epochs": 40, "lr": 1e-2, "early_stopping": 2})
    assert run.summary["stopped_early"]
    assert run.summary["epochs_completed"] == run.summary["best_epoch"] + 2 < 40
    assert len(RunDir(run.path).read_metrics()) == run.summary["epochs_completed"]


class FlipLabels(TrainerHook):
    def __init__(self) -> None:
        self.epochs: list[int] = []

    def on_epoch_start(self, trainer: Trainer, epoch: int):
        self.epochs.append(epoch)
        rows = torch.arange(trainer.train_labels.shape[0])
        return rows, 1.0 - trainer.train_labels.cpu()

    def on_epoch_end(self, trainer: Trainer, epoch: int, metrics: dict[str, float]) -> None:
        metrics["hook/epoch_squared"] = epoch * epoch


def test_an_epoch_hook_chooses_the_labels_trained_on_and_adds_metrics(data, tmp_path) -> None:
    hook = FlipLabels()
    _train(data, tmp_path / "run", model="mr", hooks=(hook,), lr=3e-3, epochs=6)
    assert hook.epochs == [1, 2, 3, 4, 5, 6]
    rows = RunDir(tmp_path / "run").read_metrics()
    assert rows[-1]["val/accuracy"] < 0.4
    assert [r["hook/epoch_squared"] for r in rows] == [e * e for e in range(1, 7)]


class InverseMR(MR):
    calls = 0

    def preference_loss(self, output, labels, annotators=None):
        InverseMR.calls += 1
        return bradley_terry_loss(output.score, 1.0 - labels)


def test_a_model_provided_preference_loss_replaces_the_default_objective(data) -> None:
    ds, pool = data
    train, val = pool.split(0.1, 0)
    torch.manual_seed(0)
    model = InverseMR(model_preset("smoke"), ds.obs_dim, ds.act_dim)
    config = TrainConfig(epochs=6, batch_size=64, lr=3e-3)
    trainer = Trainer(model, config, SegmentBank(ds, train), torch.as_tensor(train.label), SegmentBank(ds, val),
                      torch.as_tensor(val.label))
    summary = trainer.fit()
    assert InverseMR.calls == 6 * 3 and summary["finished"]
    assert evaluate_pairs(model, SegmentBank(ds, val), torch.as_tensor(val.label)).accuracy < 0.4


def test_learning_rate_warms_up_linearly_then_decays_by_cosine_to_the_floor() -> None:
    cfg = TrainConfig(lr=1.0, min_lr_ratio=0.1)
    assert lr_at(0, 100, 10, cfg) == pytest.approx(0.1)
    assert lr_at(9, 100, 10, cfg) == pytest.approx(1.0)
    assert lr_at(10, 100, 10, cfg) == pytest.approx(1.0)
    assert lr_at(55, 100, 10, cfg) == pytest.approx(0.55)
    assert lr_at(100, 100, 10, cfg) == pytest.approx(0.1)


def test_presets_are_the_documented_sizes() -> None:
    assert (TRAIN_PRESETS["smoke"].epochs, TRAIN_PRESETS["smoke"].batch_size) == (2, 64)
    assert (TRAIN_PRESETS["paper"].epochs, TRAIN_PRESETS["paper"].batch_size, TRAIN_PRESETS["paper"].lr) == (
        10_000, 256, 1e-4)
    assert TRAIN_PRESETS["cpu"].batch_size == 256 and 50 <= TRAIN_PRESETS["cpu"].epochs <= 70


def test_an_invalid_train_config_names_the_field() -> None:
    with pytest.raises(PrefMoEError, match="val_fraction"):
        TrainConfig(val_fraction=1.5)
    with pytest.raises(PrefMoEError, match="unknown field"):
        TrainConfig().replace(epochz=3)


def test_cuda_requested_without_a_gpu_is_a_user_error(monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(PrefMoEError, match="CUDA"):
        resolve_device("cuda")
    assert resolve_device("auto") == torch.device("cpu")


def test_load_reward_model_restores_the_best_weights_without_pickle(data, tmp_path) -> None:
    run = _train(data, tmp_path / "run", model="mr")
    model, config = load_reward_model(run.path)
    ds, pool = data
    bank = SegmentBank(ds, pool)
    b = bank.pairs(torch.arange(10))
    assert torch.equal(model(b.observations, b.actions, b.timesteps, b.mask).score,
                       run.model(b.observations, b.actions, b.timesteps, b.mask).score)
    assert config["model"] == "mr"
    with pytest.raises(PrefMoEError, match="config.json"):
        load_reward_model(tmp_path / "nowhere")


def test_tensorboard_logging_writes_event_files_next_to_the_csv(data, tmp_path) -> None:
    ds, pool = data
    train_reward_model(ds, pool, model="mr", preset="smoke", out=tmp_path / "run", device="cpu", tensorboard=True)
    assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))


class SpyMR(MR):
    def __init__(self, *args) -> None:
        super().__init__(*args)
        self.batch_sizes: list[int] = []

    def forward(self, observations, actions, timesteps, mask):
        if self.training:
            self.batch_sizes.append(observations.shape[0])
        return super().forward(observations, actions, timesteps, mask)


def test_each_step_is_one_forward_over_both_segments_of_every_pair(data) -> None:
    ds, pool = data
    train, val = pool.split(0.1, 0)
    model = SpyMR(model_preset("smoke"), ds.obs_dim, ds.act_dim)
    Trainer(model, TrainConfig(epochs=1, batch_size=64), SegmentBank(ds, train), torch.as_tensor(train.label),
            SegmentBank(ds, val), torch.as_tensor(val.label)).fit()
    assert model.batch_sizes == [128, 128, 2 * (180 - 128)]  # so PrefMoE's load balance sees all 2B segments


class NaNLossMR(MR):
    def preference_loss(self, output, labels, annotators=None):
        return bradley_terry_loss(output.score, labels) * float("nan")


def test_a_diverging_run_stops_with_a_user_error_naming_the_learning_rate(data) -> None:
    ds, pool = data
    train, val = pool.split(0.1, 0)
    model = NaNLossMR(model_preset("smoke"), ds.obs_dim, ds.act_dim)
    trainer = Trainer(model, TrainConfig(epochs=2, batch_size=64), SegmentBank(ds, train),
                      torch.as_tensor(train.label), SegmentBank(ds, val), torch.as_tensor(val.label))
    with pytest.raises(PrefMoEError, match="diverged.*epoch 1.*learning rate"):
        trainer.fit()


def test_a_parameter_groups_lr_scale_multiplies_the_scheduled_learning_rate(data) -> None:
    from prefmoe.models.annotator import AnnotatorMixture

    ds, pool = data
    train, val = pool.split(0.1, 0)
    model = AnnotatorMixture(model_preset("smoke").replace(annotators=4, membership_lr_scale=50.0, max_timestep=10),
                             ds.obs_dim, ds.act_dim)
    model.fit_annotators(train.annotators())
    config = TrainConfig(epochs=1, batch_size=64, lr=1e-3)
    trainer = Trainer(model, config, SegmentBank(ds, train), torch.as_tensor(train.label), SegmentBank(ds, val),
                      torch.as_tensor(val.label))
    trainer.fit()
    network, memberships = trainer.optimizer.param_groups
    assert memberships["lr"] == pytest.approx(50.0 * network["lr"]) and network["lr"] > 0
    assert memberships["weight_decay"] == 0.0 and network["weight_decay"] == config.weight_decay


def test_a_single_reward_model_trains_one_parameter_group_with_the_plain_bradley_terry_loss(data) -> None:
    ds, pool = data
    train, val = pool.split(0.1, 0)
    torch.manual_seed(0)
    model = MR(model_preset("smoke"), ds.obs_dim, ds.act_dim)
    trainer = Trainer(model, TrainConfig(epochs=1, batch_size=64), SegmentBank(ds, train),
                      torch.as_tensor(train.label), SegmentBank(ds, val), torch.as_tensor(val.label))
    assert len(trainer.optimizer.param_groups) == 1
    b = trainer.train_bank.pairs(torch.arange(8))
    out = model(b.observations, b.actions, b.timesteps, b.mask)
    y = trainer.train_labels[:8]
    assert torch.equal(trainer.objective(out, y, b.annotators), bradley_terry_loss(out.score, y) + out.aux_loss)


def test_an_annotator_models_checkpoint_keeps_the_index_map_of_its_training_labels(data, tmp_path) -> None:
    ds, pool = data
    pool.annotator = pool.annotator * 10 + 3  # ids 3, 13, 23, 33
    train, val = pool.split(0.1, 0)
    only_val = val.pair_ids()[0]
    pool.annotator[pool.pair_ids() == only_val] = 99  # an annotator the training split never sees
    run = train_reward_model(ds, pool, model="prefmoe-annotator", preset="smoke", out=tmp_path / "run", device="cpu",
                             train_overrides={"epochs": 1})
    assert run.config["model_config"]["annotators"] == 4
    model, _ = load_reward_model(run.path)
    assert model.annotator_ids.tolist() == [3, 13, 23, 33]
    assert model.annotator_counts.sum().item() == train.n_labels
    assert model.slots(torch.tensor([99, 13])).tolist() == [-1, 1]


def test_models_that_ignore_annotators_keep_their_configs_free_of_the_later_fields(data, tmp_path) -> None:
    run = _train(data, tmp_path / "run", model="mr", epochs=1)
    assert "annotators" not in run.config["model_config"]
    assert not any(k.startswith("membership") for k in run.config["model_config"])
