"""Online use of a trained reward model: a gymnasium wrapper whose reward is the model's, not the environment's.

The wrapper keeps the episode's last H transitions (s_t, a_t) and scores step t on the window ending at it, built
exactly as offline relabeling builds it (windows.pad_window: left-padded, timesteps 1..n), so a policy trained
online sees the rewards relabel_rewards would give the same transitions with the same readout. Only the readouts
that read the window ending at t are causal (ONLINE_READOUTS: `last`, `window`); the others need later steps.
reset() clears the window.
"""

from __future__ import annotations

from collections import deque
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models.base import RewardModel
from prefmoe.relabel.relabel import model_readout
from prefmoe.relabel.windows import pad_window

ONLINE_READOUTS = ("last", "window")
"""The relabel readouts an online reward can give: those that read only the window ending at the current step."""


class LearnedRewardWrapper(gym.Wrapper):
    """Replace the environment's reward by `model`'s per-step reward; the true one goes to info['true_reward'].

    `horizon` is the model's window H (relabel.relabel_horizon of its run config); a Markovian model uses 1.
    `readout` is one of ONLINE_READOUTS (None: the model's `default_readout`, which must be one of them).
    """

    def __init__(self, env: gym.Env, model: RewardModel, horizon: int, readout: str | None = None) -> None:
        super().__init__(env)
        obs_shape = getattr(env.observation_space, "shape", None)
        act_shape = getattr(env.action_space, "shape", None)
        if obs_shape is None or int(np.prod(obs_shape)) != model.obs_dim:
            raise PrefMoEError(f"environment observations of shape {obs_shape} do not match the reward model's "
                               f"{model.obs_dim} dims")
        if act_shape is None or int(np.prod(act_shape)) != model.act_dim:
            raise PrefMoEError(f"environment actions of shape {act_shape} do not match the reward model's "
                               f"{model.act_dim} dims")
        if horizon < 1:
            raise PrefMoEError(f"reward window horizon must be positive, got {horizon}")
        self.readout = "last" if model.markovian else model_readout(model, readout)
        if self.readout not in ONLINE_READOUTS:
            raise PrefMoEError(f"readout {self.readout!r} reads steps after t, which an online reward has not seen; "
                               f"give readout= one of {', '.join(ONLINE_READOUTS)}")
        self.model = model.eval()
        self.horizon = 1 if model.markovian else int(horizon)
        self._device = next(model.parameters()).device
        self._obs: deque[np.ndarray] = deque(maxlen=self.horizon)
        self._act: deque[np.ndarray] = deque(maxlen=self.horizon)
        self._last_obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs.clear()
        self._act.clear()
        self._last_obs = np.asarray(obs, dtype=np.float32).reshape(-1)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._last_obs is None:
            raise PrefMoEError("LearnedRewardWrapper.step called before reset")
        self._obs.append(self._last_obs)
        self._act.append(np.asarray(action, dtype=np.float32).reshape(-1))
        obs, true_reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = np.asarray(obs, dtype=np.float32).reshape(-1)
        info = {**info, "true_reward": float(true_reward)}
        return obs, self._reward(), terminated, truncated, info

    @torch.inference_mode()
    def _reward(self) -> float:
        window = pad_window(np.stack(self._obs), np.stack(self._act), self.horizon)
        tensors = [torch.from_numpy(a).to(self._device) for a in window]
        if self.readout == "window":  # the window's score over its real steps, as relabel_rewards' `window`
            return float(self.model(*tensors).score[0]) / len(self._obs)
        return float(self.model.last_step_rewards(*tensors)[0])
