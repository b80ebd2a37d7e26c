"""The rewards a mixture of Bradley-Terry experts can relabel with, by name.

A mixture of Bradley-Terry experts (prefmoe-annotator, prefmoe-router-likelihood) identifies each expert's reward
only up to its own additive constant, so one segment read by one expert and another read by a different one are not
comparable; a relabeling reward weights the experts the same way for every segment:

- `population`: sum_k pi_k r^k_t, pi the model's share of the labels per expert (the crowd's reward);
- `majority`: r^k_t of the expert with the largest pi_k (the lowest index on a tie);
- `expert-k`: r^k_t of expert k.

A model may hold further names of its own (`extra`), whose weights it gives itself.
"""

from __future__ import annotations

import re

import torch

POPULATION = "population"
MAJORITY = "majority"
EXPERT = "expert-"
"""The prefix of one expert's reward name, `expert-k`."""


def expert_reward_name(k: int) -> str:
    return f"{EXPERT}{k}"


def reward_names(experts: int, extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Every reward name of a K-expert mixture, the default (`population`) first, a model's own names after it."""
    return (POPULATION, *extra, MAJORITY, *(expert_reward_name(k) for k in range(experts)))


def reward_name_problem(name: str, experts: int | None = None, extra: tuple[str, ...] = ()) -> str | None:
    """Why `name` is none of `reward_names(experts, extra)` (experts None: any k), or None when it is one."""
    match = re.fullmatch(rf"{EXPERT}(\d+)", name)
    if name in (POPULATION, MAJORITY, *extra) or (match and (experts is None or int(match[1]) < experts)):
        return None
    names = ", ".join((POPULATION, *extra))
    return f"choose from {names}, {MAJORITY} or expert-k, k < {'K' if experts is None else experts}"


def reward_weights(name: str, pi: torch.Tensor) -> torch.Tensor:
    """(K,) the weights of reward `name` (`population`, `majority` or `expert-k`) over the experts, from the
    population shares pi (K,)."""
    if name == POPULATION:
        return pi
    k = int(pi.argmax()) if name == MAJORITY else int(name.removeprefix(EXPERT))
    w = pi.new_zeros(pi.shape[0])
    w[k] = 1.0
    return w
