"""TorchRL loss modules."""

from .stl import STLRobustnessLoss

__all__ = ["STLRobustnessLoss"]
