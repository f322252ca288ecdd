import os

import matplotlib
import pytest
import torch
from hypothesis import settings

matplotlib.use("Agg")
torch.set_num_threads(1)

settings.register_profile("ci", deadline=None, print_blob=True, derandomize=True)
settings.register_profile("dev", deadline=None, print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture(autouse=True)
def _one_thread():
    """Each test starts on one torch thread: the CLI sets a command's own count for the process
    (``train-skills`` and ``train-dynamics`` use their configs' ``threads``)."""
    torch.set_num_threads(1)
    yield
