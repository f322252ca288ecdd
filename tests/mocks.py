"""Shared test doubles."""

from tensordict.nn import TensorDictModuleBase


class SyntheticDynamics(TensorDictModuleBase):
    """A known VFS map: the active skill's value rises toward 1, the others decay (and couple)."""

    def __init__(self, k: int, rise: float = 0.6, decay: float = 0.7, couple: float = 0.1):
        super().__init__()
        self.k, self.rise, self.decay, self.couple = k, rise, decay, couple
        self.in_keys, self.out_keys = ["vfs", "action"], ["vfs"]
        self.names = None

    def step(self, z, hot):
        hot = hot.to(z.dtype)
        up = z + self.rise * (1 - z)
        down = self.decay * z + self.couple * z.roll(1, -1)
        return (hot * up + (1 - hot) * down).clamp(0, 1)

    def forward(self, td):
        td.set("vfs", self.step(td.get("vfs"), td.get("action")))
        return td
