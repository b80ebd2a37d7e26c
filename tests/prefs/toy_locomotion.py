"""A toy Hopper-like dataset whose rewards follow the v5 reward (healthy + forward - ctrl) so criteria are meaningful.

Episodes differ in skill (forward speed), effort (action size), posture and jerkiness independently, so the style
criteria are not just copies of the task reward.
"""

from __future__ import annotations

import numpy as np

from prefmoe.data.dataset import OfflineDataset


def make_locomotion_dataset(n_episodes: int = 40, length: int = 120, seed: int = 0) -> OfflineDataset:
    rng = np.random.default_rng(seed)
    obs_l, act_l, rew_l, term_l, tout_l = [], [], [], [], []
    for e in range(n_episodes):
        skill, effort, wobble, jerk = rng.uniform(0, 1, size=4)
        n = length if e % 4 else int(rng.integers(length // 2, length))  # every 4th episode falls early
        speed = 2.0 * skill + 0.6 * np.sin(np.arange(n) / (5 + 20 * rng.random())) + rng.normal(0, 0.3, n)
        smooth_a = np.cumsum(rng.normal(0, 0.2, size=(n, 3)), axis=0) * 0.2
        act = np.clip(effort * (np.tanh(smooth_a) + jerk * rng.normal(0, 0.7, size=(n, 3))), -1, 1)
        obs = rng.normal(0, 0.1, size=(n, 11))
        obs[:, 0] = 1.25 - 0.3 * wobble * np.abs(np.sin(np.arange(n) / 7)) + rng.normal(0, 0.02, n)
        obs[:, 1] = wobble * 0.2 * np.sin(np.arange(n) / 3)
        obs[:, 5] = speed
        term = np.zeros(n, bool)
        tout = np.zeros(n, bool)
        if n < length:
            term[-1] = True
        else:
            tout[-1] = True
        healthy = 1.0 - term
        rew = healthy + speed - 1e-3 * (act**2).sum(axis=1)
        obs_l.append(obs), act_l.append(act), rew_l.append(rew), term_l.append(term), tout_l.append(tout)
    obs = np.concatenate(obs_l).astype(np.float32)
    next_obs = np.concatenate([obs[1:], obs[-1:]])
    terminals = np.concatenate(term_l)
    next_obs[terminals] = obs[terminals]  # the fallen state, not the next episode's reset
    return OfflineDataset(
        observations=obs, actions=np.concatenate(act_l).astype(np.float32),
        rewards=np.concatenate(rew_l).astype(np.float32), next_observations=next_obs,
        terminals=terminals, timeouts=np.concatenate(tout_l), metadata={"env_id": "Hopper-v5"},
        source="toy-hopper",
    )


def make_antmaze_dataset(n_episodes: int = 30, length: int = 200, seed: int = 0) -> OfflineDataset:
    """A toy AntMaze: the x-y position (obs[:2]) drifts toward a per-episode goal with a per-episode skill; reward 1
    within 0.5 of the goal (sparse, as in AntMaze)."""
    rng = np.random.default_rng(seed)
    obs_l, nxt_l, act_l, goal_l = [], [], [], []
    for _ in range(n_episodes):
        goal = rng.uniform(-8, 8, size=2)
        skill = rng.uniform(0, 1)
        xy = np.zeros((length + 1, 2))
        xy[0] = rng.uniform(-8, 8, size=2)
        for t in range(length):
            to_goal = goal - xy[t]
            step = 0.15 * skill * to_goal / max(np.linalg.norm(to_goal), 1e-6) + rng.normal(0, 0.1, 2)
            xy[t + 1] = xy[t] + step
        obs = np.concatenate([xy[:-1], rng.normal(0, 0.1, size=(length, 27))], axis=1)
        nxt = np.concatenate([xy[1:], rng.normal(0, 0.1, size=(length, 27))], axis=1)
        obs_l.append(obs), nxt_l.append(nxt), goal_l.append(np.tile(goal, (length, 1)))
        act_l.append(rng.uniform(-1, 1, size=(length, 8)))
    obs, nxt, goal = np.concatenate(obs_l), np.concatenate(nxt_l), np.concatenate(goal_l)
    reward = (np.linalg.norm(nxt[:, :2] - goal, axis=1) <= 0.5).astype(np.float32)
    n = obs.shape[0]
    timeouts = np.zeros(n, bool)
    timeouts[length - 1::length] = True
    return OfflineDataset(
        observations=obs.astype(np.float32), actions=np.concatenate(act_l).astype(np.float32), rewards=reward,
        next_observations=nxt.astype(np.float32), terminals=np.zeros(n, bool), timeouts=timeouts,
        infos={"goal": goal.astype(np.float32)}, metadata={"env_id": "AntMaze_Medium-v5"}, source="toy-antmaze",
    )
