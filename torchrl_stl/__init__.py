"""torchrl-stl: planning Signal Temporal Logic tasks in a Value Function Space, on TorchRL."""

__version__ = "0.1.0"
