"""bf16 training: autocast around forward and loss only, fp32 master weights; fp32 stays the default."""

from __future__ import annotations

import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.models.config import model_preset
from prefmoe.models.registry import build_model
from prefmoe.training.batches import SegmentBatch
from prefmoe.training.config import TrainConfig
from prefmoe.training.loss import preference_loss
from prefmoe.training.trainer import training_step


def _batch(pairs: int = 3, t: int = 6) -> tuple[SegmentBatch, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    n = 2 * pairs
    batch = SegmentBatch(observations=torch.randn(n, t, 4, generator=g), actions=torch.rand(n, t, 2, generator=g),
                         timesteps=torch.arange(1, t + 1).expand(n, t).clone(), mask=torch.ones(n, t, dtype=bool))
    return batch, torch.tensor([1.0, 0.0, 0.5])


def _model(name: str) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(name, model_preset("smoke").replace(width=16, dropout=0.0, experts=2, max_timestep=6), 4, 2)


def test_fp32_is_the_default_and_other_precisions_are_rejected() -> None:
    assert TrainConfig().precision == "fp32"
    with pytest.raises(PrefMoEError, match="precision"):
        TrainConfig(precision="fp16")


def test_fp32_training_step_is_the_plain_forward_backward_step() -> None:
    batch, y = _batch()
    a, b = _model("prefmmt"), _model("prefmmt")
    opt_a, opt_b = torch.optim.AdamW(a.parameters(), lr=1e-2), torch.optim.AdamW(b.parameters(), lr=1e-2)
    training_step(a, opt_a, batch, y, preference_loss, grad_clip=1.0)
    loss = preference_loss(b(batch.observations, batch.actions, batch.timesteps, batch.mask), y)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(b.parameters(), 1.0)
    opt_b.step()
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))


@pytest.mark.parametrize("name", ["pt", "prefmoe"])
def test_bf16_step_keeps_fp32_weights_and_gradients_close_to_fp32(name: str) -> None:
    torch.set_num_threads(1)
    batch, y = _batch()
    a, b = _model(name), _model(name)
    opt_a, opt_b = torch.optim.SGD(a.parameters(), lr=0.0), torch.optim.SGD(b.parameters(), lr=0.0)
    _, loss32 = training_step(a, opt_a, batch, y, preference_loss)
    _, loss16 = training_step(b, opt_b, batch, y, preference_loss, precision="bf16")
    assert all(p.dtype == torch.float32 and p.grad.dtype == torch.float32 for p in b.parameters())
    assert float(loss16.detach()) == pytest.approx(float(loss32.detach()), abs=2e-2)
    g32 = torch.cat([p.grad.flatten() for p in a.parameters()])
    g16 = torch.cat([p.grad.flatten() for p in b.parameters()])
    assert torch.nn.functional.cosine_similarity(g32, g16, dim=0) > 0.98
