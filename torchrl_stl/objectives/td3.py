"""TD3 for goal-conditioned skills whose critic is a value function space entry (HER training).

:class:`GoalTD3` trains a :class:`~torchrl_stl.modules.SkillLibrary`'s actor with TD3 (twin
critics ``Q(s, a, g)``, target policy smoothing, a delayed actor and delayed targets) on a 0/1
terminal reward, and regresses the library's critic ``V(s, g)`` on ``min Q(s, pi(s, g), g)``: the
value of the deterministic skill, so ``V ~ gamma ** (steps to reach)``. It is written on plain
tensors with fused Adam, which was faster than TorchRL's ``TD3Loss`` here (docs/RESULTS.md,
``benchmarks/td3_update.py``).
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
from torch import nn
from torchrl.modules import MLP

from ..networks import ACTIVATIONS as _ACTIVATIONS
from ..networks import with_goal_block

__all__ = ["GoalQNet", "GoalTD3"]


class GoalQNet(nn.Module):
    """``Q(s, a, g) = mlp([goal-conditioned inputs of (s, g), a])``, inputs built as the library's.

    Args:
        inputs: the library critic's input builder (``inputs(observation, goal)``; no parameters
            of its own are trained here).
        n_in: its output size.
        action_dim: the action size.
        hidden: hidden widths.
        activation: the activation class.
    """

    def __init__(self, inputs, n_in: int, action_dim: int, hidden: Sequence[int], activation):
        super().__init__()
        self._inputs = [inputs]  # a list: not registered as a submodule
        self.mlp = MLP(in_features=n_in + action_dim, out_features=1, num_cells=list(hidden),
                       activation_class=activation)

    def forward(self, observation, goal, action, avoid=None):
        return self.mlp(torch.cat([self._inputs[0](observation, goal, avoid), action], -1)).squeeze(-1)


class GoalTD3(nn.Module):
    """TD3 on a skill library's actor, with the library's critic regressed on the twin critics.

    Args:
        lib: the :class:`~torchrl_stl.modules.SkillLibrary` (its ``actor_net`` and ``critic_net``).
        n_in: the size of the library critic's inputs.
        action_dim: the action size.

    Keyword Args:
        gamma: discount.
        lr: Adam learning rate of actor, critics and V.
        hidden: hidden widths of the critics.
        activation: activation name of the critics (``SkillLibrary``'s).
        action_l2: penalty on the squared actions of the actor loss.
        polyak: the target networks' soft-update weight.
        inside_fraction: extra share of each V batch with the goal already reached (target 1).
        inside_radius: radius of the goal disc those states are drawn in (``None``: none drawn).
        anchor: see below.
        policy_lr: Adam learning rate of actor and V (``None``: ``lr``; lower for a warm start).
        goal_block: the observation columns of the goal's position relative to the achieved one
            (a ``slice``), or ``(offset, size)``: the block of each row's goal colour (the goal
            one-hot picks it), for observations that keep every colour's block.

    ``anchor > 0`` adds ``anchor * (pi(s, g) - pi_0(s, g))^2`` to the actor loss, ``pi_0`` a frozen
    copy of the actor as it was built (a warm start): fresh critics then cannot drag a good
    warm-started policy far off before they are accurate.

    An avoid set (reach-avoid skills) reaches every network through ``avoid`` (``[B, k]``
    multi-hot) of :meth:`update`; ``terminal`` marks steps that ended their episode as a failure
    (an avoided disc entered, the cube lost): their target is the reward alone (0 unless reached).
    """

    def __init__(self, lib, n_in: int, action_dim: int, *, gamma: float, lr: float, hidden: Sequence[int],
                 activation: str, action_l2: float, polyak: float, inside_fraction: float = 0.0,
                 inside_radius: float | None = None, goal_block: slice | None = None, anchor: float = 0.0,
                 policy_lr: float | None = None):
        super().__init__()
        act = _ACTIVATIONS[activation]
        self.lib, self.gamma, self.action_l2, self.polyak = lib, gamma, action_l2, polyak
        self.inside_fraction, self.inside, self.block = inside_fraction, inside_radius, goal_block
        self.q1 = GoalQNet(lib.critic_net.inputs, n_in, action_dim, hidden, act)
        self.q2 = GoalQNet(lib.critic_net.inputs, n_in, action_dim, hidden, act)
        self.actor_target = copy.deepcopy(lib.actor_net).requires_grad_(False)
        self.anchor = float(anchor)
        self.actor_anchor = copy.deepcopy(lib.actor_net).requires_grad_(False) if self.anchor > 0 else None
        self.q1_target = copy.deepcopy(self.q1).requires_grad_(False)
        self.q2_target = copy.deepcopy(self.q2).requires_grad_(False)
        plr = lr if policy_lr is None else policy_lr
        self.opt_actor = torch.optim.Adam(lib.actor_net.parameters(), lr=plr, fused=True)
        self.opt_q = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=lr, fused=True)
        self.opt_v = torch.optim.Adam(lib.critic_net.parameters(), lr=plr, fused=True)

    def pi(self, net, obs, goal, avoid=None):
        return torch.tanh(net(obs, goal, avoid)[0])

    def update(self, obs, goal, action, next_obs, reward, *, actor_turn: bool, generator, avoid=None,
               terminal=None, learn_policy: bool = True, actor_obs=None, next_actor_obs=None) -> dict:
        """One update on a batch (``reward``: 1 where the step reached, terminal; ``terminal``: also
        terminal, a failure; ``avoid``: the avoid sets); the losses. ``learn_policy=False`` trains
        the critics only (actor and V kept: a critic warm-up under a warm-started actor).

        ``actor_obs`` / ``next_actor_obs``: what the actor sees of ``obs`` / ``next_obs`` where that
        differs from the state (an asymmetric actor-critic: e.g. a perception estimate with its
        errors): the critics and V read the state, the actor acts, and is judged, on its own view."""
        row = {"loss_qvalue": self._critic_step(obs, goal, action, next_obs, reward, generator, avoid, terminal,
                                                next_actor_obs=next_actor_obs)}
        if not learn_policy:
            return row
        pa = self.pi(self.lib.actor_net, obs if actor_obs is None else actor_obs, goal, avoid)
        if actor_turn:
            row["loss_actor"] = self._actor_step(obs, goal, pa, avoid, actor_obs=actor_obs)
        row["loss_v"] = self._value_step(obs, goal, pa.detach(), generator, avoid)
        return row

    def _critic_step(self, obs, goal, action, next_obs, reward, generator, avoid=None, terminal=None, *,
                     next_actor_obs=None) -> float:
        with torch.no_grad():
            noise = (torch.randn(action.shape, generator=generator) * 0.2).clamp(-0.5, 0.5)
            seen = next_obs if next_actor_obs is None else next_actor_obs
            na = (self.pi(self.actor_target, seen, goal, avoid) + noise).clamp(-1, 1)
            nq = torch.minimum(self.q1_target(next_obs, goal, na, avoid), self.q2_target(next_obs, goal, na, avoid))
            # terminal on success (and on failure); the return of a 0/1 terminal reward lies in [0, 1]
            go_on = 1 - reward if terminal is None else (1 - reward) * (~terminal.bool()).to(reward.dtype)
            y = (reward + self.gamma * go_on * nq).clamp(0.0, 1.0)
        lq = ((self.q1(obs, goal, action, avoid) - y).square().mean()
              + (self.q2(obs, goal, action, avoid) - y).square().mean())
        self.opt_q.zero_grad(set_to_none=True)
        lq.backward()
        self.opt_q.step()
        return float(lq.detach())

    def _actor_step(self, obs, goal, pa, avoid=None, *, actor_obs=None) -> float:
        la = -self.q1(obs, goal, pa, avoid).mean() + self.action_l2 * pa.square().mean()
        if self.actor_anchor is not None:
            with torch.no_grad():
                pa0 = self.pi(self.actor_anchor, obs if actor_obs is None else actor_obs, goal, avoid)
            la = la + self.anchor * (pa - pa0).square().mean()
        self.opt_actor.zero_grad(set_to_none=True)
        la.backward()
        self.opt_actor.step()
        with torch.no_grad():
            for net, tgt in ((self.lib.actor_net, self.actor_target), (self.q1, self.q1_target),
                             (self.q2, self.q2_target)):
                for p, pt in zip(net.parameters(), tgt.parameters()):
                    pt.lerp_(p, self.polyak)
        return float(la.detach())

    def _value_step(self, obs, goal, pa, generator, avoid=None) -> float:
        # V(s, g) <- min_i Q_i(s, pi(s, g), g), the value of the deterministic skill, and V = 1 where
        # the goal is already reached
        with torch.no_grad():
            target = torch.minimum(self.q1(obs, goal, pa, avoid), self.q2(obs, goal, pa, avoid)).clamp(0.0, 1.0)
        v_obs, v_goal, v_avoid = obs, goal, avoid
        m = int(round(self.inside_fraction * obs.shape[0]))
        if m and self.inside is not None:
            ins = obs[:m].clone()
            ang = torch.rand(m, generator=generator) * 2 * torch.pi
            rad = self.inside * torch.rand(m, generator=generator).sqrt()
            rel = torch.stack([rad * torch.cos(ang), rad * torch.sin(ang)], -1)
            if isinstance(self.block, slice):
                ins[:, self.block] = rel
            else:  # (offset, size): the block of each row's goal colour
                off, size = self.block
                ins = with_goal_block(ins, goal[:m].argmax(-1), rel, offset=off, size=size)
            v_obs, v_goal = torch.cat([obs, ins]), torch.cat([goal, goal[:m]])
            v_avoid = None if avoid is None else torch.cat([avoid, avoid[:m]])
            target = torch.cat([target, torch.ones(m)])
        lv = (self.lib.critic_net(v_obs, v_goal, v_avoid).squeeze(-1) - target).square().mean()
        self.opt_v.zero_grad(set_to_none=True)
        lv.backward()
        self.opt_v.step()
        return float(lv.detach())

    def _parts(self) -> tuple:
        parts = ("q1", "q2", "actor_target", "q1_target", "q2_target", "opt_actor", "opt_q", "opt_v")
        return parts + (("actor_anchor",) if self.actor_anchor is not None else ())

    def state_dict(self, *args, **kwargs):
        return {key: getattr(self, key).state_dict() for key in self._parts()}

    def load_state_dict(self, sd, *args, **kwargs):
        for key in self._parts():
            getattr(self, key).load_state_dict(sd[key])
