"""TorchRL transforms."""

from .vfs import VFSTransform

__all__ = ["VFSTransform"]
