"""Offline datasets: the container, its file formats, builders and where files are found."""

from prefmoe.data.dataset import OfflineDataset

__all__ = ["OfflineDataset"]
