"""TrainConfig: how a reward model is fitted to a preference pool; TRAIN_PRESETS are data, not code branches."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from prefmoe.config_base import ConfigDict

PRECISIONS = ("fp32", "bf16")


@dataclass(frozen=True)
class TrainConfig(ConfigDict):
    epochs: int = 60
    """Passes over the training pairs."""
    batch_size: int = 256
    """Pairs per optimizer step (one forward over 2 x batch_size segments)."""
    lr: float = 1e-4
    """Peak AdamW learning rate, reached after the warm-up and then decayed with a cosine to `min_lr_ratio * lr`."""
    weight_decay: float = 1e-4
    """AdamW decoupled weight decay."""
    warmup_epochs: float = 0.0
    """Linear warm-up from 0 to `lr`, in epochs (fractions allowed); 0 disables it."""
    min_lr_ratio: float = 0.0
    """Final learning rate of the cosine decay as a fraction of `lr`."""
    grad_clip: float = 0.0
    """Clip the global gradient norm to this value; 0 disables clipping."""
    val_fraction: float = 0.1
    """Share of the pool's pairs held out for validation (split by pair with the run's seed)."""
    early_stopping: int = 0
    """Stop after this many epochs without a lower validation loss; 0 trains all epochs."""
    checkpoint_every: int = 1
    """Write the resumable `last` checkpoint every this many epochs (and always after the final epoch)."""
    eval_batch_size: int = 512
    """Pairs per forward pass when scoring the validation split."""
    precision: str = "fp32"
    """fp32, or bf16: forward and loss under CPU/CUDA autocast to bfloat16 (AMX matmuls), fp32 master weights,
    gradients and optimizer state; validation always scores in fp32."""

    choices: ClassVar[dict[str, Any]] = {"precision": PRECISIONS}

    def validate(self) -> None:
        for name in ("epochs", "batch_size", "checkpoint_every", "eval_batch_size"):
            self.require(getattr(self, name) >= 1, name, "at least 1")
        for name in ("weight_decay", "warmup_epochs", "grad_clip", "early_stopping"):
            self.require(getattr(self, name) >= 0, name, "at least 0")
        self.require(self.lr > 0, "lr", "above 0")
        self.require(0 <= self.min_lr_ratio <= 1, "min_lr_ratio", "in [0, 1]")
        self.require(0 < self.val_fraction < 1, "val_fraction", "in (0, 1)")


# The cpu preset departs from the paper's optimizer on purpose: ~60 epochs of 2,000 pairs are only ~480 steps, too
# few for lr 1e-4 to converge, so it uses a 5x higher peak with a short warm-up (and the same cosine decay). It stops
# after 10 epochs without a lower validation loss: on hopper-medium-replay (types crowd, 2,000 pairs) PrefMoE's
# validation loss is flat from about epoch 15 and its best epoch was 30 of 60, so the last third only cost time.
TRAIN_PRESETS: dict[str, TrainConfig] = {
    "smoke": TrainConfig(epochs=2, batch_size=64),
    "cpu": TrainConfig(epochs=60, batch_size=256, lr=5e-4, warmup_epochs=3.0, early_stopping=10),
    "paper": TrainConfig(epochs=10_000, batch_size=256, lr=1e-4, checkpoint_every=10),
}


def train_preset(name: str) -> TrainConfig:
    """TRAIN_PRESETS[name] (TrainConfig.from_preset)."""
    return TrainConfig.from_preset(TRAIN_PRESETS, name, "training preset")
