"""Replay stores and datasets the recipes share."""

from .episodes import EpisodeStore

__all__ = ["EpisodeStore"]
