"""Stores of whole episodes for the training recipes (hindsight relabeling)."""

from __future__ import annotations

import torch

__all__ = ["EpisodeStore"]


class EpisodeStore:
    """Whole episodes for hindsight relabeling: ``obs [E, T+1, D]``, ``action [E, T, A]``, lengths.

    ``sample`` draws an episode (uniformly), a step ``t`` and, with probability ``her_ratio``, a
    goal from the achieved positions at steps ``t+1 .. L`` of the same episode (``"future"``).

    Episodes may carry an avoid set (``avoid_dim > 0``: a ``[avoid_dim]`` multi-hot each, returned
    by :meth:`sample` with ``with_extra=True``) and end in a *failure* (``failed=True`` in
    :meth:`add`: the last step entered an avoided disc or lost the cube, a terminal state of value
    0 for every goal it does not reach). A failed episode's last state is never a relabeled goal:
    goals come from the positions at ``t+1 .. L-1`` then, the states before termination.

    Args:
        max_steps: the longest episode ``T``.
        obs_dim: the observation size ``D``.
        action_dim: the action size ``A``.
        capacity: transitions kept (a ring of ``capacity // T`` episodes).
        achieved: the observation columns of the achieved position (ManiSkill's features: the cube's x, y).
        avoid_dim: size of the per-episode avoid multi-hot (0: none stored).

    Examples:
        >>> store = EpisodeStore(3, obs_dim=4, action_dim=1, capacity=30, achieved=slice(0, 2))
        >>> store.add(torch.arange(16.0).reshape(4, 4), torch.zeros(3, 1), torch.tensor([9.0, 9.0]))
        >>> o, a, o2, g = store.sample(5, 1.0, torch.Generator().manual_seed(0))
        >>> bool(((o2 - o)[:, 0] == 4).all()), g.shape
        (True, torch.Size([5, 2]))
    """

    def __init__(self, max_steps: int, obs_dim: int, action_dim: int, capacity: int, *, achieved: slice,
                 avoid_dim: int = 0):
        self.achieved = achieved
        self.T = int(max_steps)
        self.E = max(1, capacity // self.T)
        self.obs = torch.zeros(self.E, self.T + 1, obs_dim)
        self.action = torch.zeros(self.E, self.T, action_dim)
        self.length = torch.zeros(self.E, dtype=torch.long)
        self.goal = torch.zeros(self.E, 2)
        self.avoid_dim = int(avoid_dim)
        self.avoid = torch.zeros(self.E, self.avoid_dim)
        self.goal_index = torch.zeros(self.E, dtype=torch.long)
        self.failed = torch.zeros(self.E, dtype=torch.bool)
        self.count = 0  # episodes ever added

    def __len__(self) -> int:
        return min(self.count, self.E)

    def add(self, obs: torch.Tensor, action: torch.Tensor, goal_xy: torch.Tensor, *, avoid: torch.Tensor | None = None,
            goal_index: int = 0, failed: bool = False) -> None:
        """One episode: ``obs [L+1, D]``, ``action [L, A]``, the original goal position ``[2]``; its
        avoid multi-hot, its goal colour's index and whether its last step failed (see the class)."""
        L = action.shape[0]
        i = self.count % self.E
        self.obs[i, : L + 1] = obs
        self.action[i, :L] = action
        self.length[i], self.goal[i] = L, goal_xy
        if self.avoid_dim:
            self.avoid[i] = 0 if avoid is None else avoid
        self.goal_index[i], self.failed[i] = int(goal_index), bool(failed)
        self.count += 1

    def sample(self, n: int, her_ratio: float, generator: torch.Generator, *, min_distance: float = 0.0,
               tries: int = 8, with_extra: bool = False):
        """``(obs, action, next_obs, goal_xy)`` of ``n`` transitions; with ``with_extra`` also
        ``{"avoid" [n, avoid_dim], "goal_index" [n], "failed" [n] bool}``: the episode's avoid set
        and goal colour, and whether the transition is the failing last step of its episode.

        A relabeled goal is a future cube position at least ``min_distance`` from the cube at ``t``
        (the first of ``tries`` draws that is): a goal the cube is already in is a terminal state
        the real task never visits, and with a pusher that rarely moves the cube such goals would
        be nearly all of them (the critic then learns that not pushing succeeds). Rows without
        such a future keep their episode's goal.
        """
        e = torch.randint(len(self), (n,), generator=generator)
        L = self.length[e]
        t = (torch.rand(n, generator=generator) * L).long()
        goal = self.goal[e].clone()
        her = torch.rand(n, generator=generator) < her_ratio
        eh, th, Lh = e[her], t[her], L[her]
        # the future before termination: t+1 .. L, or t+1 .. L-1 where the last step failed
        span = (Lh - th - self.failed[eh].long()).clamp(min=0)
        f = th[:, None] + 1 + (torch.rand(len(eh), tries, generator=generator) * span[:, None]).long()
        f = torch.minimum(f, Lh[:, None])
        cand = self.obs[eh[:, None], f, self.achieved]  # achieved positions
        ok = (cand - self.obs[eh, th, self.achieved][:, None]).norm(dim=-1) >= min_distance
        ok &= (span > 0)[:, None]
        first = ok.to(torch.int8).argmax(-1)
        chosen = cand[torch.arange(len(eh)), first]
        has = ok.any(-1)
        rows = her.nonzero().squeeze(-1)[has]
        goal[rows] = chosen[has]
        out = self.obs[e, t], self.action[e, t], self.obs[e, t + 1], goal
        if not with_extra:
            return out
        extra = {"avoid": self.avoid[e], "goal_index": self.goal_index[e], "failed": self.failed[e] & (t == L - 1)}
        return (*out, extra)

    def state_dict(self) -> dict:
        n = len(self)
        return {"obs": self.obs[:n].clone(), "action": self.action[:n].clone(), "length": self.length[:n].clone(),
                "goal": self.goal[:n].clone(), "count": self.count, "avoid": self.avoid[:n].clone(),
                "goal_index": self.goal_index[:n].clone(), "failed": self.failed[:n].clone()}

    def load_state_dict(self, sd: dict) -> None:
        n = sd["length"].shape[0]
        self.obs[:n], self.action[:n], self.length[:n], self.goal[:n] = sd["obs"], sd["action"], sd["length"], sd["goal"]
        if "avoid" in sd:  # stores saved before avoid sets: none avoided, goal 0, no failures
            self.avoid[:n], self.goal_index[:n], self.failed[:n] = sd["avoid"], sd["goal_index"], sd["failed"]
        self.count = sd["count"]
