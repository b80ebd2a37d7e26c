"""Several seeds of one IQL cell as one batched model: S members with stacked weights, trained in one process.

Every tensor of the S single-seed IQL objects is stacked along a new leading axis: the twin Q of all members is
one ensemble of 2S (member s holds Q members 2s and 2s + 1), V and the actor are S-member ensembles, and one
fused Adam steps all of them (Adam is elementwise, so a stacked member follows its own run). The losses are
prefmoe.rl.iql's `IQLNetworks.forward`, the code a single run uses, mapped over the members with torch.func.vmap.

Member s is the run with seed s: it starts from the networks IQL builds from that run's generator (the members
are built as single IQL objects and then stacked), draws its batches from its own generator as the separate run
does (TransitionBuffer.sample_members), and reads and writes the separate run's checkpoint format
(`member_state_dict`), so each member is saved as a normal run. It equals the separate run up to floating-point
reassociation in the batched matmuls (tests/rl/test_multiseed.py follows both for hundreds of updates).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from prefmoe.errors import PrefMoEError
from prefmoe.rl.iql import IQL, NETWORKS, TRAINED, Compiled, Losses, cosine_lr, make_adam, soft_update
from prefmoe.rl.networks import GaussianActor
from prefmoe.rl.replay import Batch


class StackedIQL:
    """S IQL members (built, and possibly resumed, as single IQL objects) trained as one model."""

    name = "iql"
    metric_names = IQL.metric_names

    def __init__(self, members: Sequence[IQL]) -> None:
        if not members:
            raise PrefMoEError("StackedIQL needs at least one member")
        template = members[0]
        self.config = c = template.config
        self.n_members = len(members)
        per_member = [m.tensors() for m in members]
        self.tensors: dict[str, torch.Tensor] = {}  # name -> (S, *the member's shape)
        with torch.no_grad():
            for key, first in per_member[0].items():
                stacked = torch.stack([t[key].detach() for t in per_member])
                self.tensors[key] = nn.Parameter(stacked) if first.requires_grad else stacked
        self.groups = [[k for k in per_member[0] if k.startswith(f"{net}.") and self.tensors[k].requires_grad]
                       for net in TRAINED]
        self.optimizer = make_adam([{"params": [self.tensors[k] for k in keys]} for keys in self.groups], c.lr)
        if template.optimizer.state:
            self.optimizer.load_state_dict(_stack_optimizer_states([m.optimizer.state_dict() for m in members]))
        self._template = copy.deepcopy(template)  # the single-run structure: the networks, state-dict keys
        losses: Losses = torch.func.vmap(self._member_losses)
        self.losses = Compiled(losses) if c.compile else losses
        self._q = [self.tensors[k] for k in self.groups[0]]
        self._q_target = [self.tensors[k.replace("q.", "q_target.", 1)] for k in self.groups[0]]

    def _member_losses(self, tensors: dict[str, torch.Tensor], batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """One member's losses: the single run's IQLNetworks.forward on that member's tensors."""
        return torch.func.functional_call(self._template.nets, tensors, (batch,))

    def update(self, batch: Batch, step: int) -> torch.Tensor:
        """One update of every member from `batch` (fields (S, B, ...)); returns the metrics (S, len(metric_names))."""
        c = self.config
        losses, metrics = self.losses(self.tensors, batch)  # (S,), (S, len(metric_names))
        self.optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()  # member s's loss reads only member s's tensors
        self.optimizer.param_groups[2]["lr"] = cosine_lr(c.lr, step, c.steps)
        self.optimizer.step()
        soft_update(self._q_target, self._q, c.polyak)
        return metrics

    def actor(self, member: int) -> GaussianActor:
        """Member `member`'s actor as a GaussianActor of its own (a copy: evaluate it, save it)."""
        actor = copy.deepcopy(self._template.actor)
        actor.load_state_dict(self._member_network("actor", member))
        return actor

    def member_state_dict(self, member: int) -> dict[str, Any]:
        """Member `member`'s state in IQL.state_dict's format (what the separate run's checkpoint holds)."""
        state: dict[str, Any] = {net: self._member_network(net, member) for net in NETWORKS}
        stacked = self.optimizer.state_dict()
        state["optimizer"] = {
            "state": {i: {k: (v if k == "step" else v[member]).clone() for k, v in s.items()}
                      for i, s in stacked["state"].items()},
            "param_groups": copy.deepcopy(stacked["param_groups"]),
        }
        return state

    def _member_network(self, net: str, member: int) -> dict[str, torch.Tensor]:
        keys = self._template.network(net).state_dict().keys()
        return {k: self.tensors[f"{net}.{k}"][member].detach().clone() for k in keys}


def _stack_optimizer_states(states: list[dict[str, Any]]) -> dict[str, Any]:
    """One Adam state dict whose moments are the members' stacked (the members must be at the same step)."""
    stacked: dict[str, Any] = {"state": {}, "param_groups": copy.deepcopy(states[0]["param_groups"])}
    for i, first in states[0]["state"].items():
        steps = {float(s["state"][i]["step"]) for s in states}
        if len(steps) != 1:
            raise PrefMoEError(f"cannot stack runs at different optimizer steps ({sorted(steps)})")
        stacked["state"][i] = {k: v if k == "step" else torch.stack([s["state"][i][k] for s in states])
                               for k, v in first.items()}
    return stacked
