"""Locomotion builder: one tiny SAC run gives every D4RL variant and resumes after a kill."""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from prefmoe.checkpoint import load_checkpoint
from prefmoe.data.build_locomotion import LocomotionBuildConfig, build_locomotion, default_work_dir
from prefmoe.data.hdf5 import load_hdf5
from prefmoe.data.sac_snapshots import SACTrainConfig, make_sac, train_sac
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError

# 600 steps (200 random), a snapshot every 200: three chunks; any snapshot is "medium".
TINY = LocomotionBuildConfig(
    train=SACTrainConfig(total_steps=600, random_steps=200, eval_every=200, eval_episodes=1, net_arch=(32, 32)),
    medium_threshold=-1e9,
    rollout_steps=300,
)


class Killed(Exception):
    pass


def _kill_after(chunk: int):
    def hook(k: int) -> None:
        if k == chunk:
            raise Killed

    return hook


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """medium-replay then medium-expert from one training run, never interrupted."""
    root = tmp_path_factory.mktemp("straight")
    build_locomotion("hopper-medium-replay", root / "mr.hdf5", TINY, progress=False)
    build_locomotion("hopper-medium-expert", root / "me.hdf5", TINY, progress=False)
    return root


def test_medium_replay_is_the_buffer_up_to_the_first_snapshot(uninterrupted: Path) -> None:
    ds = load_hdf5(uninterrupted / "mr.hdf5")
    assert ds.n_transitions == 200
    assert ds.metadata["medium_step"] == 200
    assert ds.timeouts[-1]
    assert ds.metadata["env_id"] == "Hopper-v5"
    for key in ("x_position", "x_velocity", "reward_forward", "reward_ctrl", "reward_survive"):
        assert ds.infos[key].shape == (200,)


def test_medium_expert_is_medium_then_expert_rollouts(uninterrupted: Path) -> None:
    ds = load_hdf5(uninterrupted / "me.hdf5")
    assert ds.n_transitions == 600
    assert ds.timeouts[299] or ds.terminals[299]
    evals = ds.metadata["evals"]
    assert [s for s, _ in evals] == [200, 400, 600]
    assert ds.metadata["expert_step"] == max(evals, key=lambda e: e[1])[0]
    for key in ("medium_return_threshold", "medium_episode_return_mean", "expert_episode_return_mean",
                "gymnasium_version", "behaviour_algorithm", "recipe", "recipe_id", "seed"):
        assert key in ds.metadata


def test_variants_share_one_training_work_folder(uninterrupted: Path) -> None:
    folders = [p for p in uninterrupted.iterdir() if p.is_dir()]
    spec = get_task("hopper-medium-expert")
    assert folders == [default_work_dir(uninterrupted / "me.hdf5", spec, TINY.train, 0)]


def test_medium_replay_transitions_chain_within_episodes(uninterrupted: Path) -> None:
    ds = load_hdf5(uninterrupted / "mr.hdf5")
    ends = ds.terminals | ds.timeouts
    inner = np.flatnonzero(~ends[:-1])
    np.testing.assert_allclose(ds.next_observations[inner], ds.observations[inner + 1], atol=1e-6)


def test_killed_build_resumes_to_identical_files(tmp_path: Path, uninterrupted: Path) -> None:
    out = tmp_path / "me.hdf5"
    with pytest.raises(Killed):
        build_locomotion("hopper-medium-expert", out, TINY, on_chunk=_kill_after(1), progress=False)
    assert not out.exists()
    work = default_work_dir(out, get_task("hopper-medium-expert"), TINY.train, 0)
    state, _ = load_checkpoint(work / "state")
    assert state["num_timesteps"] == 400
    build_locomotion("hopper-medium-expert", out, TINY, progress=False)
    resumed, straight = load_hdf5(out), load_hdf5(uninterrupted / "me.hdf5")
    assert resumed.metadata["evals"] == straight.metadata["evals"]
    for name in ("observations", "actions", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(straight, name))
    last_chunk = lambda root: load_checkpoint(root / "chunk-00002")[0]  # noqa: E731
    straight_work = default_work_dir(uninterrupted / "me.hdf5", get_task("hopper-medium-expert"), TINY.train, 0)
    np.testing.assert_array_equal(last_chunk(work)["observations"], last_chunk(straight_work)["observations"])


def test_a_longer_run_extends_a_shorter_one_in_its_work_folder(tmp_path: Path, uninterrupted: Path) -> None:
    spec = get_task("hopper-medium-expert")
    short, long = replace(TINY.train, total_steps=400), TINY.train
    work = default_work_dir(tmp_path / "x.hdf5", spec, short, 0)
    assert work == default_work_dir(tmp_path / "x.hdf5", spec, long, 0)
    assert train_sac(spec, short, 0, work, progress=False).chunks_done == 2
    extended = train_sac(spec, long, 0, work, progress=False)
    straight = load_hdf5(uninterrupted / "me.hdf5").metadata["evals"]
    assert [list(e) for e in extended.evals] == straight
    straight_work = default_work_dir(uninterrupted / "me.hdf5", spec, TINY.train, 0)
    np.testing.assert_array_equal(load_checkpoint(work / "chunk-00002")[0]["actions"],
                                  load_checkpoint(straight_work / "chunk-00002")[0]["actions"])
    # a shorter run on the longer run's folder sees its own chunks only and trains nothing
    again = train_sac(spec, replace(TINY.train, total_steps=200), 0, work, progress=False)
    assert [list(e) for e in again.evals] == straight[:1]
    assert load_checkpoint(work / "state")[0]["num_timesteps"] == 600


def test_random_variant_needs_no_training(tmp_path: Path) -> None:
    out = build_locomotion("halfcheetah-random", tmp_path / "r.hdf5", TINY, progress=False)
    ds = load_hdf5(out)
    assert ds.n_transitions == 300
    assert "reward_survive" not in ds.infos
    assert [p.name for p in tmp_path.iterdir()] == ["r.hdf5"]


def test_unreached_threshold_names_the_best_return(tmp_path: Path) -> None:
    config = LocomotionBuildConfig(train=SACTrainConfig(total_steps=200, random_steps=200, eval_every=200,
                                                        eval_episodes=1, net_arch=(8,)), medium_threshold=1e9)
    with pytest.raises(PrefMoEError, match="no snapshot reached the medium threshold"):
        build_locomotion("hopper-medium", tmp_path / "m.hdf5", config, progress=False)
    assert not (tmp_path / "m.hdf5").exists()


def test_build_restores_torch_threads(tmp_path: Path) -> None:
    before = torch.get_num_threads()
    build_locomotion("hopper-random", tmp_path / "r.hdf5", TINY, threads=1, progress=False)
    assert torch.get_num_threads() == before


def test_total_steps_must_be_a_multiple_of_eval_every() -> None:
    with pytest.raises(PrefMoEError, match="multiple of eval_every"):
        SACTrainConfig(total_steps=500, eval_every=200)


ONE_CHUNK = SACTrainConfig(total_steps=200, random_steps=200, eval_every=200, eval_episodes=1, net_arch=(8,))


def test_work_folder_of_another_run_is_refused(tmp_path: Path) -> None:
    config = LocomotionBuildConfig(train=ONE_CHUNK, medium_threshold=-1e9, rollout_steps=50)
    build_locomotion("hopper-medium", tmp_path / "a.hdf5", config, work_dir=tmp_path / "w", progress=False)
    with pytest.raises(PrefMoEError, match="different training run"):
        build_locomotion("hopper-medium", tmp_path / "b.hdf5", config, seed=1, work_dir=tmp_path / "w",
                         progress=False)
    assert not (tmp_path / "b.hdf5").exists()


def test_no_resume_replaces_another_runs_work_folder_and_keeps_other_files(tmp_path: Path) -> None:
    config = LocomotionBuildConfig(train=ONE_CHUNK, medium_threshold=-1e9, rollout_steps=50)
    build_locomotion("hopper-medium", tmp_path / "a.hdf5", config, seed=1, work_dir=tmp_path / "w", progress=False)
    (tmp_path / "w" / "notes.txt").write_text("mine")
    build_locomotion("hopper-medium", tmp_path / "a.hdf5", config, seed=0, work_dir=tmp_path / "w", resume=False,
                     progress=False)
    assert load_checkpoint(tmp_path / "w" / "state")[1]["seed"] == 0
    assert (tmp_path / "w" / "notes.txt").read_text() == "mine"
    assert load_hdf5(tmp_path / "a.hdf5").n_transitions == 50


@pytest.mark.slow
def test_sigkilled_cli_build_resumes_to_the_uninterrupted_file(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    args = ["--total-steps", "1000", "--random-steps", "200", "--eval-every", "200", "--eval-episodes", "1",
            "--hidden", "32,32", "--rollout-steps", "300", "--medium-threshold=-1e9", "--no-progress"]
    command = [sys.executable, "-m", "prefmoe.cli.main", "data", "build", "hopper-medium-expert"]
    straight, killed = tmp_path / "straight" / "me.hdf5", tmp_path / "killed" / "me.hdf5"
    subprocess.run([*command, "--out", str(straight), *args], check=True, capture_output=True)
    proc = subprocess.Popen([*command, "--out", str(killed), *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(killed.parent.glob("*.work/snapshot-00001.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not killed.exists()
    subprocess.run([*command, "--out", str(killed), *args], check=True, capture_output=True)
    a, b = load_hdf5(killed), load_hdf5(straight)
    for name in ("observations", "actions", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_sac_training_leaves_no_logger_folder_in_the_temp_dir(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    model = make_sac(gym.make("Pendulum-v1"), SACTrainConfig(total_steps=40, random_steps=20, eval_every=40,
                                                             eval_episodes=1, net_arch=(8,)), seed=0)
    model.learn(total_timesteps=40)
    assert not list(tmp_path.glob("SB3-*"))
