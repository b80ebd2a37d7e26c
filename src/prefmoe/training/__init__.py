"""Reward-model training: one trainer for every model, run directories, evaluation and routing analysis.

    from prefmoe.training import train_reward_model, load_reward_model
    run = train_reward_model("hopper.hdf5", "types.pool", model="prefmoe", preset="cpu", out="runs/prefmoe")
    model, config = load_reward_model("runs/prefmoe")
"""

from prefmoe.training.run import RunResult, load_reward_model, train_reward_model

__all__ = ["RunResult", "load_reward_model", "train_reward_model"]
