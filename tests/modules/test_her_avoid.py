"""Reach-avoid HER pieces on hand-built data: the nearest avoided disc, relabeling that keeps every
disc block, failures that are terminal with value 0, and the avoid-conditioned library on disk."""

import torch

from torchrl_stl.data import EpisodeStore
from torchrl_stl.modules.skills import GoalConditioned, SkillLibrary, nearest_block
from torchrl_stl.objectives.td3 import GoalTD3

COLORS = ("red", "green", "yellow", "blue")
SHARED, K, BLOCK = 16, 4, 2


def _nearest_loop(blocks, avoid):
    out, flag = torch.zeros(blocks.shape[0], blocks.shape[-1]), torch.zeros(blocks.shape[0], 1)
    for b in range(blocks.shape[0]):
        best, best_d = None, float("inf")
        for c in range(blocks.shape[1]):
            d = float(blocks[b, c].norm())
            if avoid[b, c] > 0.5 and d < best_d:
                best, best_d = c, d
        if best is None:
            flag[b] = 1.0
        else:
            out[b] = blocks[b, best]
    return out, flag


def test_nearest_avoided_block_matches_a_loop():
    gen = torch.Generator().manual_seed(0)
    blocks = torch.randn(200, K, BLOCK, generator=gen) * 0.2
    avoid = (torch.rand(200, K, generator=gen) < 0.4).float()
    avoid[:5] = 0  # some empty sets
    got, flag = nearest_block(blocks, avoid)
    want, want_flag = _nearest_loop(blocks, avoid)
    assert torch.equal(flag, want_flag) and int(flag.sum()) >= 5
    torch.testing.assert_close(got, want)


def test_nearest_aggregate_is_what_the_networks_read():
    gc = GoalConditioned(torch.nn.Identity(), (SHARED, K, BLOCK), obs_features=SHARED, goal_onehot=False, avoid=True,
                         avoid_aggregate="nearest")
    obs = torch.zeros(1, SHARED + K * BLOCK)
    obs[0, SHARED:] = torch.tensor([0.3, 0.0, -0.05, 0.02, 0.1, -0.1, 0.0, -0.2])
    goal = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    x = gc.inputs(obs, goal, torch.tensor([[0.0, 1.0, 1.0, 0.0]]))
    assert x.shape[-1] == SHARED + GoalConditioned.extra_features((SHARED, K, BLOCK), avoid=True, k=K,
                                                                  avoid_aggregate="nearest")
    torch.testing.assert_close(x[0, SHARED:], torch.tensor([0.3, 0.0, 0.0, 1.0, 1.0, 0.0, -0.05, 0.02, 0.0]))
    empty = gc.inputs(obs, goal)  # no avoid set: the empty one, flag 1
    torch.testing.assert_close(empty[0, -3:], torch.tensor([0.0, 0.0, 1.0]))


def _lib(**kw):
    return SkillLibrary(COLORS, SHARED + K * BLOCK, hidden=(8, 8), activation="relu", goal_select=(SHARED, K, BLOCK),
                        obs_features=SHARED, goal_onehot=False, **kw)


def test_avoid_conditioned_library_round_trip_and_warm_start(tmp_path):
    torch.manual_seed(0)
    reach = _lib()
    lib = _lib(avoid_conditioned=True, avoid_aggregate="nearest")
    lib.init_from(reach)
    obs = torch.randn(32, SHARED + K * BLOCK) * 0.2
    goal = torch.nn.functional.one_hot(torch.randint(K, (32,)), K).float()
    avoid = (torch.rand(32, K) < 0.5).float() * (1 - goal)
    # the warm start acts as the reach skill whatever the avoid set
    torch.testing.assert_close(lib.act(obs, goal, avoid), reach.act(obs, goal))
    with torch.no_grad():
        for p in lib.parameters():
            p.add_(0.01 * torch.randn(p.shape))
    lib.save(tmp_path / "s")
    back = SkillLibrary.load(tmp_path / "s")
    assert back.avoid_conditioned and back.avoid_aggregate == "nearest"
    assert back.manifest["avoid_aggregate"] == "nearest"
    torch.testing.assert_close(back.act(obs, goal, avoid), lib.act(obs, goal, avoid))
    torch.testing.assert_close(back.value(obs, goal, avoid), lib.value(obs, goal, avoid))
    assert not torch.allclose(lib.act(obs, goal, avoid), lib.act(obs, goal, torch.zeros_like(avoid)))


def test_failed_episode_never_relabels_to_its_terminal_state():
    """A failed episode (its last step entered an avoided disc): relabeled goals come from the
    positions before termination only, and only its last transition is flagged terminal."""
    T = 5
    store = EpisodeStore(T, obs_dim=3, action_dim=1, capacity=10 * T, achieved=slice(0, 2), avoid_dim=K)
    obs = torch.zeros(T + 1, 3)
    obs[:, 0] = torch.arange(T + 1) * 1.0  # achieved x = step index
    obs[:, 2] = torch.arange(T + 1) * 1.0
    store.add(obs, torch.zeros(T, 1), torch.tensor([99.0, 99.0]), avoid=torch.tensor([0.0, 1.0, 0.0, 1.0]),
              goal_index=2, failed=True)
    o, _, o2, g, x = store.sample(4000, 1.0, torch.Generator().manual_seed(0), with_extra=True)
    t = o[:, 2].long()
    relabeled = g[:, 0] != 99.0
    assert bool((g[relabeled, 0] <= T - 1).all()) and bool((g[relabeled, 0] > t[relabeled]).all())
    assert bool((~relabeled == (t == T - 1)).all())  # the last transition has no future before the failure
    assert torch.equal(x["failed"], t == T - 1) and bool((x["goal_index"] == 2).all())
    assert torch.equal(x["avoid"], torch.tensor([[0.0, 1.0, 0.0, 1.0]]).expand(4000, K))
    # the same episode without the failure relabels to its last state too
    store2 = EpisodeStore(T, obs_dim=3, action_dim=1, capacity=10 * T, achieved=slice(0, 2), avoid_dim=K)
    store2.add(obs, torch.zeros(T, 1), torch.tensor([99.0, 99.0]))
    _, _, _, g2, x2 = store2.sample(4000, 1.0, torch.Generator().manual_seed(0), with_extra=True)
    assert bool((g2[:, 0] == T).any()) and not bool(x2["failed"].any())


def test_relabel_in_place_keeps_the_other_discs():
    from torchrl_stl.recipes.train_skills_her import relabel_in_place

    obs = torch.randn(3, SHARED + K * BLOCK)
    goal_xy = torch.randn(3, 2)
    gi = torch.tensor([0, 2, 3])
    out, onehot = relabel_in_place(obs, goal_xy, gi, SHARED, BLOCK, K)
    for b in range(3):
        for c in range(K):
            cols = slice(SHARED + c * BLOCK, SHARED + (c + 1) * BLOCK)
            want = goal_xy[b] - obs[b, 3:5] if c == gi[b] else obs[b, cols]
            torch.testing.assert_close(out[b, cols], want)
    assert torch.equal(onehot.argmax(-1), gi)


def _td3(lib, gamma=0.9):
    return GoalTD3(lib, SHARED + GoalConditioned.extra_features((SHARED, K, BLOCK), avoid=True, k=K,
                                                              avoid_aggregate="nearest"),
                   2, gamma=gamma, lr=1e-3, hidden=(8, 8), activation="relu", action_l2=0.0, polyak=0.05)


def _constant(qnet, value):
    last = [m for m in qnet.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(value)


def test_failures_are_terminal_with_value_zero():
    """Critic targets: a failed step is 0 (not bootstrapped), a reached one 1, others gamma * Q'."""
    lib = _lib(avoid_conditioned=True, avoid_aggregate="nearest")
    td3 = _td3(lib, gamma=0.9)
    for q in (td3.q1_target, td3.q2_target):
        _constant(q, 1.0)
    for q in (td3.q1, td3.q2):
        _constant(q, 0.5)
    n = 8
    obs, nobs = torch.randn(n, SHARED + K * BLOCK), torch.randn(n, SHARED + K * BLOCK)
    goal = torch.nn.functional.one_hot(torch.zeros(n, dtype=torch.long), K).float()
    avoid, act = torch.zeros(n, K), torch.zeros(n, 2)
    gen = torch.Generator().manual_seed(0)

    def loss(reward, terminal):
        td3.opt_q.param_groups[0]["lr"] = 0.0  # measure the loss, do not move
        return td3._critic_step(obs, goal, act, nobs, torch.full((n,), reward), gen, avoid,
                                torch.full((n,), terminal))

    assert abs(loss(0.0, True) - 2 * 0.5**2) < 1e-6       # y = 0
    assert abs(loss(0.0, False) - 2 * (0.5 - 0.9) ** 2) < 1e-6  # y = gamma * 1
    assert abs(loss(1.0, True) - 2 * 0.5**2) < 1e-6       # y = 1: reaching wins


def test_maniskill_defaults_are_the_reach_avoid_assets_and_paper_keeps_the_old_ones():
    import json

    from torchrl_stl.assets import default_dynamics_path, default_skills_path

    assert default_skills_path("maniskill").name == "reach_avoid"
    assert default_dynamics_path("maniskill").name == "dynamics_reach_avoid"
    assert default_skills_path("maniskill", paper=True).name == "skills"
    assert default_dynamics_path("maniskill", paper=True).name == "dynamics"
    lib = SkillLibrary.load(default_skills_path("maniskill"))
    assert lib.avoid_conditioned and lib.avoid_aggregate == "nearest" and lib.meta["env_name"] == "maniskill"
    assert lib.meta["env"] == {}  # the pipeline's env: no workspace termination, no avoid draws
    from torchrl_stl.modules import VFSDynamics
    from torchrl_stl.modules.options import OptionSet

    man = json.loads((default_dynamics_path("maniskill") / "manifest.json").read_text())
    assert man["data"]["tau"] == 50 and man["data"]["horizon"] == 6
    model = VFSDynamics.load(default_dynamics_path("maniskill"), k=lib.k, names=lib.names)
    assert model.options == OptionSet.reach_avoid(lib.names)  # over the (goal, avoid set) options


def test_a_scene_error_moves_the_cube_and_disc_blocks_consistently():
    from torchrl_stl.envs.maniskill import SCENE_DIM, features_of, scene_noise, scene_of, with_scene_error

    gen = torch.Generator().manual_seed(0)
    tcp, vel = torch.randn(5, 3, generator=gen), torch.randn(5, 3, generator=gen)
    scene = torch.randn(5, SCENE_DIM + 2 * K, generator=gen) * 0.1
    f = features_of(tcp, vel, scene)
    err = scene_noise((5,), 0.01, K, gen)
    assert bool((err[:, 2:SCENE_DIM] == 0).all()) and 0.005 < float(err[:, :2].std()) < 0.02
    seen = with_scene_error(f, err)
    torch.testing.assert_close(scene_of(seen), scene + err)
    torch.testing.assert_close(seen[:, 0:3], tcp)  # the proprioception is what it is
    torch.testing.assert_close(seen[:, 11:14], vel)
    # the gripper-to-cube vector and each disc-minus-cube block follow the estimated cube
    torch.testing.assert_close(seen[:, 6:9] - f[:, 6:9], torch.cat([err[:, :2], torch.zeros(5, 1)], -1))
    blocks = (seen[:, SHARED:] - f[:, SHARED:]).unflatten(-1, (K, 2))
    torch.testing.assert_close(blocks, err[:, SCENE_DIM:].unflatten(-1, (K, 2)) - err[:, None, :2])
    torch.testing.assert_close(with_scene_error(f, torch.zeros_like(err)), f)


def test_the_asymmetric_update_acts_on_the_actor_s_view_and_judges_on_the_state():
    """actor_obs = obs is the plain update, bit for bit; another view changes the actor's step."""
    import copy

    torch.manual_seed(0)
    lib = _lib(avoid_conditioned=True, avoid_aggregate="nearest")
    base = _td3(lib)
    n = 16
    gen0 = torch.Generator().manual_seed(1)
    obs, nobs = torch.randn(n, SHARED + K * BLOCK, generator=gen0), torch.randn(n, SHARED + K * BLOCK, generator=gen0)
    goal = torch.nn.functional.one_hot(torch.randint(K, (n,), generator=gen0), K).float()
    avoid, act = (torch.rand(n, K, generator=gen0) < 0.3).float(), torch.rand(n, 2, generator=gen0) * 2 - 1
    reward = (torch.rand(n, generator=gen0) < 0.3).float()

    def run(**views):
        td3 = copy.deepcopy(base)
        row = td3.update(obs, goal, act, nobs, reward, actor_turn=True, generator=torch.Generator().manual_seed(2),
                         avoid=avoid, **views)
        return row, [p.detach().clone() for p in td3.lib.actor_net.parameters()]

    plain, same = run(), run(actor_obs=obs, next_actor_obs=nobs)
    assert plain[0] == same[0] and all(torch.equal(a, b) for a, b in zip(plain[1], same[1]))
    other = run(actor_obs=obs + 0.5, next_actor_obs=nobs + 0.5)
    assert other[0]["loss_actor"] != plain[0]["loss_actor"]
    assert not all(torch.equal(a, b) for a, b in zip(plain[1], other[1]))


def test_obs_noise_needs_the_reach_avoid_layout():
    import pytest

    from torchrl_stl.recipes.train_skills_her import HERTrainConfig

    with pytest.raises(ValueError, match="reach-avoid layout"):
        HERTrainConfig(obs_noise=0.01)
    with pytest.raises(ValueError, match="obs_noise must be"):
        HERTrainConfig(obs_noise=-1.0, avoid_prob=0.5)
    assert HERTrainConfig(obs_noise=0.01, avoid_prob=0.5).obs_noise == 0.01
