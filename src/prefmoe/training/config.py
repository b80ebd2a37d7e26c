"""TrainConfig: how a reward model is fitted to a preference pool; TRAIN_PRESETS are data, not code branches."""

from __future__ import annotations

from dataclasses import dataclass

from prefmoe.config_base import ConfigDict
from prefmoe.errors import unknown_name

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

    def __post_init__(self) -> None:
        checks = {
            "epochs": self.epochs >= 1,
            "batch_size": self.batch_size >= 1,
            "lr": self.lr > 0,
            "weight_decay": self.weight_decay >= 0,
            "warmup_epochs": self.warmup_epochs >= 0,
            "min_lr_ratio": 0 <= self.min_lr_ratio <= 1,
            "grad_clip": self.grad_clip >= 0,
            "val_fraction": 0 < self.val_fraction < 1,
            "early_stopping": self.early_stopping >= 0,
            "checkpoint_every": self.checkpoint_every >= 1,
            "eval_batch_size": self.eval_batch_size >= 1,
            "precision": self.precision in PRECISIONS,
        }
        self.check_fields(checks)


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
    if name not in TRAIN_PRESETS:
        raise unknown_name("training preset", name, TRAIN_PRESETS)
    return TRAIN_PRESETS[name]
