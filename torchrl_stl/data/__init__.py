"""Replay stores and datasets the recipes share."""

from .collected import interrupted_collection, load_dataset, open_buffer, write_memmap
from .episodes import EpisodeStore

__all__ = ["EpisodeStore", "interrupted_collection", "load_dataset", "open_buffer", "write_memmap"]
