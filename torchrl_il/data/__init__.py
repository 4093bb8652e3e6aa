"""Data: demonstration datasets (checked raw tensor files), their train/validation split, DAgger's rounds,
and their exchange as Minari and LeRobot v3 datasets."""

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
from torchrl_il.data.interchange import export_dataset

__all__ = [
    "DatasetError",
    "DatasetMismatchError",
    "DemoDataset",
    "RoundStore",
    "export_dataset",
    "load_demonstrations",
    "save_demonstrations",
    "spec_summary",
    "split_by_episode",
]
