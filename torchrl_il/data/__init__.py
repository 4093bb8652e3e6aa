"""Data: demonstration datasets and their train/validation split."""

from torchrl_il.data.corrective import collect_corrective
from torchrl_il.data.aggregation import RoundStore
from torchrl_il.data.demonstrations import (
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
