from __future__ import annotations

import torch

from prefmoe.training.run import train_reward_model
from tests.conftest import make_dataset
from tests.training.planted import action_sum_pool


def test_a_run_results_repr_is_its_path_model_and_best_epoch_not_the_module(tmp_path) -> None:
    torch.set_num_threads(1)
    ds = make_dataset(n_episodes=6, length=30)
    result = train_reward_model(ds, action_sum_pool(ds, n_pairs=60, seg=8), model="mr", preset="smoke",
                                out=tmp_path / "run", device="cpu", train_overrides={"epochs": 1})
    text = repr(result)
    assert text.startswith(f"RunResult({tmp_path / 'run'}: mr trained, 1 epochs, best epoch 1: val loss ")
    assert "parameters)" in text and "Linear" not in text and len(text) < 200
