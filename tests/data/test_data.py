"""The replay stores of torchrl_stl.data: the HER episode store."""

import torch

from torchrl_stl.data import EpisodeStore
from torchrl_stl.envs.maniskill import CUBE_XY  # the cube's x, y in ManiSkill's features (no simulator needed)


def test_episode_store_relabels_with_future_achieved_positions():
    store = EpisodeStore(max_steps=6, obs_dim=24, action_dim=2, capacity=60, achieved=CUBE_XY)
    for e in range(3):
        L = 3 + e
        obs = torch.zeros(L + 1, 24)
        obs[:, 3] = torch.arange(L + 1) + 100 * e  # cube x encodes (episode, step)
        obs[:, 4] = e
        store.add(obs, torch.zeros(L, 2), torch.tensor([-1.0, -1.0]))
    g = torch.Generator().manual_seed(0)
    o, a, o2, goal = store.sample(2000, 0.5, g)
    ep = o[:, 4].long()
    t = o[:, 3] - 100 * ep
    torch.testing.assert_close(o2[:, 3], o[:, 3] + 1)  # next step of the same episode
    her = goal[:, 0] >= 0
    assert 0.4 < float(her.float().mean()) < 0.6
    f = goal[her, 0] - 100 * ep[her]
    assert bool((f >= t[her] + 1).all()) and bool((f <= (3 + ep[her])).all())  # a future step, within the episode
    assert bool((goal[her, 1] == ep[her].float()).all())
    assert bool((goal[~her] == -1).all())
    # a cube that never moves offers no future goal at a distance: the episode's own goal is kept
    still = EpisodeStore(max_steps=6, obs_dim=24, action_dim=2, capacity=60, achieved=CUBE_XY)
    still.add(torch.zeros(5, 24), torch.zeros(4, 2), torch.tensor([-1.0, -1.0]))
    _, _, _, goal = still.sample(200, 1.0, g, min_distance=0.05)
    assert bool((goal == -1).all())
    _, _, _, goal = still.sample(200, 1.0, g, min_distance=0.0)
    assert bool((goal == 0).all())
