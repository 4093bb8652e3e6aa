"""Data: demonstration datasets (checked raw tensor files), their train/validation split, DAgger's rounds."""

from torchrl_il.data.corrective import collect_corrective
from torchrl_il.data.aggregation import RoundStore
from torchrl_il.data.demonstrations import (
    DatasetError,
    DatasetMismatchError,
    DemoDataset,
    collect_demonstrations,
    collect_episodes,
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
    "collect_corrective",
    "collect_demonstrations",
    "collect_episodes",
    "load_demonstrations",
    "save_demonstrations",
    "spec_summary",
    "split_by_episode",
]
