from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from prefmoe.checkpoint import checkpoint_digest
from prefmoe.cli.main import main
from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.errors import PrefMoEError
from prefmoe.relabel.relabel import TRUE_REWARD, relabel_rewards
from prefmoe.training.run import load_reward_model, train_reward_model
from prefmoe.training.run_dir import RunDir
from tests.cli.conftest import write_toy_files
from tests.conftest import make_dataset
from tests.training.planted import action_sum_pool


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A dataset file and a PrefMoE run trained briefly on it (2 experts, smoke preset)."""
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("relabel_cli")
    data, pool = write_toy_files(tmp)
    train_reward_model(data, pool, model="prefmoe", preset="smoke", out=tmp / "run", device="cpu",
                       model_overrides={"experts": 2}, train_overrides={"epochs": 1})
    return data, tmp / "run"


def test_relabel_writes_learned_rewards_true_rewards_and_provenance(trained, tmp_path, capsys) -> None:
    data, run = trained
    out = tmp_path / "relabeled.hdf5"
    assert main(["relabel", str(run), "--dataset", str(data), "--out", str(out), "--batch-size", "16",
                 "--device", "cpu", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "relabeled by prefmoe (window 8, readout window)" in printed and "Spearman per step" in printed
    src, rel = load_hdf5(data), load_hdf5(out)
    model, _ = load_reward_model(run)
    np.testing.assert_allclose(rel.rewards, relabel_rewards(model, src, 8), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(rel.infos[TRUE_REWARD], src.rewards)
    np.testing.assert_array_equal(rel.observations, src.observations)
    meta = rel.metadata["relabel"]
    assert meta["run_dir"] == str(run) and meta["model"] == "prefmoe" and meta["horizon"] == 8
    assert meta["dataset_fingerprint"] == src.fingerprint() and meta["prefmoe_version"]
    assert -1 <= meta["fidelity"]["spearman_step"] <= 1
    assert meta["checkpoint_sha256"] == checkpoint_digest(run / "checkpoints" / "best")  # the weights it read


def test_relabel_from_the_last_checkpoint_names_that_checkpoints_weights(trained, tmp_path, capsys) -> None:
    data, run = trained
    out = tmp_path / "from-last.hdf5"
    assert main(["relabel", str(run), "--dataset", str(data), "--out", str(out), "--checkpoint", "last",
                 "--device", "cpu", "--quiet"]) == 0
    assert load_hdf5(out).metadata["relabel"]["checkpoint_sha256"] == checkpoint_digest(run / "checkpoints" / "last")
    with pytest.raises(PrefMoEError, match="unknown checkpoint 'first' \\(best or last\\)"):
        RunDir(run).checkpoint_path("first")


def test_relabel_with_stride_records_the_approximation_in_json(trained, tmp_path, capsys) -> None:
    data, run = trained
    out = tmp_path / "strided.hdf5"
    assert main(["relabel", str(run), "--dataset", str(data), "--out", str(out), "--stride", "4", "--json",
                 "--readout", "last", "--device", "cpu"]) == 0
    meta = json.loads(capsys.readouterr().out)
    assert meta["stride"] == 4 and meta["exact"] is False and meta["transitions_per_s"] > 0
    assert load_hdf5(out).metadata["relabel"]["stride"] == 4


@pytest.mark.parametrize(("extra", "message"), [
    (["--stride", "9"], "stride must be in 1..8"),
    (["--stride", "0"], "--stride must be at least 1"),
    (["--batch-size", "0"], "--batch-size must be at least 1"),
])
def test_bad_relabel_options_exit_2_with_one_line_and_write_nothing(trained, tmp_path, capsys, extra, message):
    data, run = trained
    out = tmp_path / "x.hdf5"
    assert main(["relabel", str(run), "--dataset", str(data), "--out", str(out), "--quiet", *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_relabel_refuses_a_missing_run_and_overwriting_its_input(trained, tmp_path, capsys) -> None:
    data, run = trained
    assert main(["relabel", str(tmp_path / "nope"), "--dataset", str(data), "--out", str(tmp_path / "o.hdf5")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    before = data.read_bytes()
    assert main(["relabel", str(run), "--dataset", str(data), "--out", str(data)]) == 2
    assert "is the input dataset" in capsys.readouterr().err
    assert data.read_bytes() == before


def test_relabel_of_a_dataset_of_another_task_names_the_mismatch(trained, tmp_path, capsys) -> None:
    _, run = trained
    other = save_hdf5(make_dataset(n_episodes=2, length=10, obs_dim=3), tmp_path / "other.hdf5")
    assert main(["relabel", str(run), "--dataset", str(other), "--out", str(tmp_path / "o.hdf5")]) == 2
    assert "other.hdf5" in capsys.readouterr().err


def _inspect(argv: list[str]) -> int:
    """`prefmoe reward inspect ...` through its own register() (cli/reward.py adds it to the reward group)."""
    import argparse

    from prefmoe.cli.reward_inspect import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["inspect", *argv])
    return args.func(args)


def test_reward_inspect_writes_a_png_with_the_episode_and_its_routing(trained, tmp_path, capsys) -> None:
    data, run = trained
    png = tmp_path / "ep.png"
    assert _inspect([str(run), "--dataset", str(data), "--episode", "2", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "episode 2 (30 steps)" in printed and "routing weights of 2 experts" in printed


def test_reward_inspect_of_an_episode_out_of_range_names_it(trained, tmp_path) -> None:
    from prefmoe.errors import PrefMoEError

    data, run = trained
    with pytest.raises(PrefMoEError, match="episode 99 out of range"):
        _inspect([str(run), "--dataset", str(data), "--episode", "99", "--out", str(tmp_path / "x.png")])
    assert not (tmp_path / "x.png").exists()


def test_relabel_accepts_a_task_name_and_records_the_task(trained, tmp_path, monkeypatch, capsys) -> None:
    data, run = trained
    folder = tmp_path / "data"
    folder.mkdir()
    (folder / "hopper-medium-replay.hdf5").write_bytes(data.read_bytes())
    monkeypatch.setenv("PREFMOE_DATA", str(folder))
    out = tmp_path / "named.hdf5"
    assert main(["relabel", str(run), "--dataset", "hopper-medium-replay", "--out", str(out), "--quiet"]) == 0
    rel = load_hdf5(out)
    assert rel.metadata["task"] == "hopper-medium-replay"
    assert rel.metadata["relabel"]["dataset"].endswith("hopper-medium-replay.hdf5")


def test_relabel_with_an_expert_of_the_annotator_model_names_it_in_the_provenance(tmp_path, capsys) -> None:
    data = save_hdf5(make_dataset(n_episodes=6, length=30), tmp_path / "toy.hdf5")
    ds = load_hdf5(data)
    pool = action_sum_pool(ds, n_pairs=60, seg=8)
    train_reward_model(ds, pool, model="prefmoe-annotator", preset="smoke", out=tmp_path / "run", device="cpu",
                       model_overrides={"experts": 2}, train_overrides={"epochs": 1})
    out = tmp_path / "expert.hdf5"
    assert main(["relabel", str(tmp_path / "run"), "--dataset", str(data), "--out", str(out), "--expert", "1",
                 "--device", "cpu", "--quiet"]) == 0
    assert "prefmoe-annotator (expert-1 reward)" in capsys.readouterr().out
    assert load_hdf5(out).metadata["relabel"]["reward"] == "expert-1"


def test_relabel_with_an_expert_of_a_single_reward_model_exits_2_naming_the_run(trained, tmp_path, capsys) -> None:
    data, run = trained
    out = tmp_path / "x.hdf5"
    assert main(["relabel", str(run), "--dataset", str(data), "--out", str(out), "--expert", "0", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(run) in err and "single reward" in err and err.count("\n") == 1
    assert not out.exists()
