"""Data: demonstration datasets and their train/validation split."""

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
    "collect_demonstrations",
    "collect_episodes",
    "load_demonstrations",
    "save_demonstrations",
    "spec_summary",
    "split_by_episode",
]
