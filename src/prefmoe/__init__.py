"""prefmoe: robust preference-based reward learning for offline reinforcement learning."""

__version__ = "0.1.0"
