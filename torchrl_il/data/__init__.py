"""Data: demonstration datasets (checked raw tensor files), their train/validation split, DAgger's rounds."""

from torchrl_il.data.aggregation import RoundStore
from torchrl_il.data.demonstrations import (
    DatasetError,
    DatasetMismatchError,
    DemoDataset,
    load_demonstrations,
    save_demonstrations,
    spec_summary,
    split_by_episode,
)

__all__ = [
    "DatasetError",
    "DatasetMismatchError",
    "DemoDataset",
    "RoundStore",
    "load_demonstrations",
    "save_demonstrations",
    "spec_summary",
    "split_by_episode",
]
