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


class LineEnv:
    """Factory of a tiny batched 1-D world for LTL tasks: the robot moves on [-1, 1] by ``0.1 a``;
    proposition ``left`` holds at ``x < -0.7``, ``right`` at ``x > 0.7``; starts in [-0.3, 0.3]."""

    colors = ("left", "right")

    def __call__(self, num_envs, *, max_steps=30, seed=0):
        return _LineEnv(num_envs, max_steps=max_steps, seed=seed)


def _line_env_class():
    import torch
    from tensordict import TensorDict
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class LineWorld(EnvBase):
        batch_locked = False
        colors = ("left", "right")

        def __init__(self, num_envs, *, max_steps=30, seed=0):
            super().__init__(batch_size=torch.Size([num_envs]))
            self.max_steps, self.obs_dim = max_steps, 1
            self.rng = torch.Generator().manual_seed(seed)
            B = self.batch_size
            self.observation_spec = Composite(
                observation=Unbounded(shape=(*B, 1)), pos=Unbounded(shape=(*B, 1)),
                steps=Unbounded(shape=B, dtype=torch.int64),
                inside=Categorical(2, shape=(*B, 2), dtype=torch.bool), shape=B)
            self.state_spec = Composite(pos=Unbounded(shape=(*B, 1)), steps=Unbounded(shape=B, dtype=torch.int64),
                                        shape=B)
            self.action_spec = Bounded(-1.0, 1.0, shape=(*B, 1))
            self.reward_spec = Unbounded(shape=(*B, 1))
            flag = Categorical(2, shape=(*B, 1), dtype=torch.bool)
            self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=B)

        def _set_seed(self, seed):
            self.rng.manual_seed(int(seed or 0))

        def _obs(self, pos, steps):
            inside = torch.cat([pos < -0.7, pos > 0.7], -1)
            return {"observation": pos, "pos": pos, "steps": steps, "inside": inside}

        def _reset(self, td=None, **kw):
            shape = td.batch_size if td is not None else self.batch_size
            pos = (torch.rand(*shape, 1, generator=self.rng) * 0.6 - 0.3)
            steps = torch.zeros(shape, dtype=torch.int64)
            out = self._obs(pos, steps)
            if td is not None and "_reset" in td.keys() and "pos" in td.keys():
                m = td["_reset"].reshape(*shape, -1).any(-1)
                out["pos"] = torch.where(m[..., None], pos, td["pos"])
                out["steps"] = torch.where(m, steps, td["steps"])
                out = self._obs(out["pos"], out["steps"])
            f = torch.zeros(*shape, 1, dtype=torch.bool)
            return TensorDict({**out, "done": f, "terminated": f.clone(), "truncated": f.clone()}, shape)

        def _step(self, td):
            pos = (td["pos"] + 0.1 * td["action"].clamp(-1, 1)).clamp(-1, 1)
            steps = td["steps"] + 1
            trunc = (steps >= (self.max_steps or 10**9))[..., None]
            return TensorDict({**self._obs(pos, steps), "reward": torch.zeros(*td.batch_size, 1),
                               "done": trunc, "terminated": torch.zeros_like(trunc), "truncated": trunc},
                              td.batch_size)

    return LineWorld


def _LineEnv(num_envs, *, max_steps=30, seed=0):
    return _line_env_class()(num_envs, max_steps=max_steps, seed=seed)
