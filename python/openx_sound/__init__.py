"""Readers for OpenX-Sound datasets built by the `openx-sound` tool (pure pyarrow + numpy)."""

from .loader import Augment, Dataset, Episode, Observation, window_samples
from .torch_dataset import VSLADataset, collate
from . import hf

__all__ = ["hf", "Augment", "Dataset", "Episode", "Observation", "VSLADataset", "collate", "window_samples"]
