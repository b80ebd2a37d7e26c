"""Several seeds of one cell trained as one batched model, each written to a normal run directory."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from prefmoe.checkpoint import load_checkpoint
from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError
from prefmoe.rl.config import IQLConfig
from prefmoe.rl.policy_run import evaluate_run, run_status, seed_run_dirs, train_policies, train_policy

TINY = IQLConfig(steps=80, batch_size=64, hidden_dim=32, eval_every=40, eval_episodes=1, final_eval_episodes=2,
                 checkpoint_every=20, log_every=20, device="cpu")
EVAL_STEPS = 40
SEEDS = (0, 1)


def _train_seeds(ds: OfflineDataset, out: Path, config: IQLConfig = TINY, **kw: object) -> list[dict]:
    return train_policies(ds, seed_run_dirs(out, SEEDS), [replace(config, seed=s) for s in SEEDS],
                          progress=False, eval_max_steps=EVAL_STEPS, **kw)


def _files(run: Path) -> set[str]:
    return {str(p.relative_to(run)) for p in run.rglob("*") if p.is_file()}


def test_each_seed_dir_is_the_separate_run_of_its_seed(hopper_dataset: OfflineDataset, tmp_path: Path) -> None:
    together = _train_seeds(hopper_dataset, tmp_path / "cell")
    for seed, result in zip(SEEDS, together, strict=True):
        alone = train_policy(hopper_dataset, tmp_path / f"alone{seed}", replace(TINY, seed=seed), progress=False,
                             eval_max_steps=EVAL_STEPS)
        run, single = tmp_path / "cell" / f"seed{seed}", tmp_path / f"alone{seed}"
        assert _files(run) == _files(single)
        assert result["seeds"] == alone["seeds"]  # the same evaluation episodes
        assert [e["step"] for e in result["evaluations"]] == [40, 80]
        assert result["returns"] == pytest.approx(alone["returns"], rel=1e-3)
        a, _ = load_checkpoint(run / "policy")
        b, _ = load_checkpoint(single / "policy")
        for key, value in b["actor"].items():
            torch.testing.assert_close(a["actor"][key], value, rtol=1e-4, atol=1e-5)
        with (run / "metrics.csv").open() as f, (single / "metrics.csv").open() as g:
            ours, theirs = list(csv.DictReader(f)), list(csv.DictReader(g))
        assert [(r["step"], r["kind"]) for r in ours] == [(r["step"], r["kind"]) for r in theirs]
        train = [(float(r["losses/q"]), float(s["losses/q"])) for r, s in zip(ours, theirs, strict=True)
                 if r["kind"] == "train"]
        assert [x for x, _ in train] == pytest.approx([y for _, y in train], rel=1e-4)
    assert together[0]["seeds"] != together[1]["seeds"]


def test_a_seed_dir_evaluates_like_a_single_run(hopper_dataset: OfflineDataset, tmp_path: Path) -> None:
    results = _train_seeds(hopper_dataset, tmp_path / "cell", replace(TINY, steps=30, eval_every=0))
    again = evaluate_run(tmp_path / "cell" / "seed1", eval_max_steps=EVAL_STEPS)
    assert again["returns"] == results[1]["returns"] and again["best"] == results[1]["best"]


def test_interrupted_seeds_resume_to_the_uninterrupted_state(hopper_dataset: OfflineDataset,
                                                             tmp_path: Path) -> None:
    config = replace(TINY, eval_every=0)
    full = _train_seeds(hopper_dataset, tmp_path / "full", config)
    cut = _train_seeds(hopper_dataset, tmp_path / "cut", config, stop_after=50)  # killed 10 updates after step 40
    assert cut == [{"state": "interrupted", "step": 50, "steps": 80}] * 2
    assert [run_status(d)["step"] for d in seed_run_dirs(tmp_path / "cut", SEEDS)] == [40, 40]
    resumed = _train_seeds(hopper_dataset, tmp_path / "cut", config)
    for seed in SEEDS:
        a, _ = load_checkpoint(tmp_path / "full" / f"seed{seed}" / "checkpoints" / "latest")
        b, _ = load_checkpoint(tmp_path / "cut" / f"seed{seed}" / "checkpoints" / "latest")
        assert torch.equal(a["generator"], b["generator"])
        for net in ("actor", "q", "q_target", "value"):
            for key, value in a["algo"][net].items():
                assert torch.equal(value, b["algo"][net][key]), (seed, net, key)
        for key, state in a["algo"]["optimizer"]["state"].items():
            assert torch.equal(state["exp_avg_sq"], b["algo"]["optimizer"]["state"][key]["exp_avg_sq"])
    assert [r["returns"] for r in resumed] == [r["returns"] for r in full]
    assert _train_seeds(hopper_dataset, tmp_path / "cut", config) == resumed  # finished: reported as it is


def test_seed_dirs_at_different_steps_are_refused(hopper_dataset: OfflineDataset, tmp_path: Path) -> None:
    config = replace(TINY, eval_every=0)
    train_policy(hopper_dataset, tmp_path / "cell" / "seed0", config, progress=False, stop_after=25)  # ckpt at 20
    with pytest.raises(PrefMoEError, match="stopped at different steps"):
        _train_seeds(hopper_dataset, tmp_path / "cell", config)


def test_runs_trained_together_may_differ_only_in_their_seed(hopper_dataset: OfflineDataset,
                                                             tmp_path: Path) -> None:
    dirs = seed_run_dirs(tmp_path, SEEDS)
    with pytest.raises(PrefMoEError, match="only in their seed, not in steps"):
        train_policies(hopper_dataset, dirs, [TINY, replace(TINY, seed=1, steps=10)], progress=False)
    with pytest.raises(PrefMoEError, match="repeat a seed"):
        train_policies(hopper_dataset, dirs, [TINY, TINY], progress=False)
    assert not tmp_path.joinpath("seed0").exists()
