"""ZoneEnv: the Safety Gym "zones" navigation benchmark as a batched, pure-PyTorch TorchRL env.

Faithful, constant by constant, to ``docs/zones-env.md`` (the Point robot of Safety Gym with
its pseudo-lidar over coloured zones). All state lives in the tensordict, so stepping is a pure
function of ``(state, action)`` and runs on any device and any batch shape.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, OneHot, Unbounded

from ..viz import figure_to_rgb
from ._specs import done_spec
from .zone_drawing import plot_zones
from .zone_task import (
    DiscSignal,
    ZoneTaskEnv,
    brake_with_env,
    draw_zones,
    first_clear,
    goal_outcome,
    retreat_with_env,
    zone_layout,
)

__all__ = ["ZoneEnv", "ZoneConstants", "ZONE_COLORS", "pseudo_lidar", "yaw_rate", "zones_contract"]

ZONE_COLORS = ("black", "red", "white", "yellow")


@dataclass(frozen=True)
class ZoneConstants:
    """Constants of the original environment (zones-env.md). Lengths in metres, times in s."""

    wall: float = 2.3  # robot centre limit: inner wall face 2.4 minus robot radius 0.1
    zone_radius: float = 0.25
    robot_init: float = 2.1  # robot ~ U[-2.1, 2.1]^2
    zone_init: float = 1.95  # zones ~ U[-1.95, 1.95]^2
    zone_sep: float = 1.10  # min zone-zone distance
    robot_sep: float = 0.95  # min robot-zone distance at reset
    candidates: int = 100  # rejection candidates per zone
    dt: float = 0.02  # 10 substeps of 0.002 s
    accel: float = 2.89085  # G = 0.015 / 0.00518879 m/s^2 at saturated force
    force_sat: float = 0.05  # |a0| at which the actuator force saturates
    alpha: float = 0.96226005  # closed form of 10 implicit-Euler substeps
    beta: float = 0.01958247
    gamma: float = 0.01958247
    delta: float = 2.16650109e-4
    obs_scale: tuple = (3.0, 3.0, 1.5, 1.5, 3.0)  # body acc x/y, body vel x/y, yaw rate


C = ZoneConstants()
# effective yaw rate (rad/s) against |a1|, measured on the original MuJoCo model
_YAW_A = (0.0, 0.08, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
_YAW_W = (0.0, 0.0, 0.033, 0.264, 0.494, 0.644, 0.779, 0.999, 1.357, 1.690, 2.059, 2.439, 2.813, 2.999)


@functools.lru_cache(maxsize=None)
def _yaw_table(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The yaw table as tensors, built once per dtype and device (constants; not inference tensors,
    so they may be used under autograd whichever mode first asked for them)."""
    with torch.inference_mode(False):
        return torch.tensor(_YAW_A, dtype=dtype, device=device), torch.tensor(_YAW_W, dtype=dtype, device=device)


@functools.lru_cache(maxsize=None)
def _bins(num_bins: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    with torch.inference_mode(False):
        return torch.arange(num_bins, device=device, dtype=dtype)


def yaw_rate(a1: torch.Tensor, model: Literal["table", "linear"] = "table") -> torch.Tensor:
    """Yaw rate (rad/s) for the clipped yaw command ``a1``: the measured table or ``3 * a1``."""
    if model == "linear":
        return 3.0 * a1
    xs, ys = _yaw_table(a1.dtype, a1.device)
    x = a1.abs()
    i = torch.searchsorted(xs, x.contiguous()).clamp(1, len(_YAW_A) - 1)
    x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
    w = y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return torch.sign(a1) * w


def pseudo_lidar(
    robot_pos: torch.Tensor, heading: torch.Tensor, zone_pos: torch.Tensor, num_bins: int, gain: float = 1.0
) -> torch.Tensor:
    """Safety Gym's aliased exponential pseudo-lidar, one per colour.

    Args:
        robot_pos: ``[*B, 2]``; heading: ``[*B]``; zone_pos: ``[*B, C, Z, 2]``.

    Returns:
        ``[*B, C, num_bins]``: per bin the max over zones of the colour of ``exp(-gain * dist)``
        spread over the bin and its neighbours by the angular alias.
    """
    rel = zone_pos - robot_pos[..., None, None, :]
    c, s = torch.cos(heading)[..., None, None], torch.sin(heading)[..., None, None]
    x = c * rel[..., 0] + s * rel[..., 1]  # robot frame: x forward, y left
    y = -s * rel[..., 0] + c * rel[..., 1]
    dist = torch.sqrt(x * x + y * y)
    angle = torch.remainder(torch.atan2(y, x), 2 * math.pi)
    bin_size = 2 * math.pi / num_bins
    pos = angle / bin_size
    b = pos.floor().clamp(0, num_bins - 1)
    alias = pos - b
    sensor = torch.exp(-gain * dist)
    bins = _bins(num_bins, zone_pos.dtype, zone_pos.device)
    b = b[..., None]
    hit = torch.where(bins == b, sensor[..., None], 0.0)
    hit = torch.maximum(hit, torch.where(bins == torch.remainder(b + 1, num_bins), (alias * sensor)[..., None], 0.0))
    hit = torch.maximum(
        hit, torch.where(bins == torch.remainder(b - 1, num_bins), ((1 - alias) * sensor)[..., None], 0.0)
    )
    return hit.amax(-2)


class ZoneEnv(ZoneTaskEnv):
    """The zones navigation benchmark (Point robot, coloured zones, pseudo-lidar), batched.

    Args:
        batch_size: number of parallel envs, e.g. ``[1024]`` (``[]`` for one).

    Keyword Args:
        num_bins: lidar bins per colour (paper: 10).
        colors: zone colour names, in observation order.
        zones_per_color: zones of each colour.
        goal: ``None`` (no goal: reward 0, never terminates), ``"random"`` (a goal colour drawn per
            env at every reset) or a colour name (fixed goal). With a goal, reward is 1 on
            entering a zone of the goal colour, which terminates the episode.
        max_steps: time limit (truncation, not termination); ``None`` for none.
        step_penalty: subtracted from the reward on every step that does not reach the goal.
        goal_reward: ``"reach"`` (reward 1 on entering a goal zone, terminal: the paper) or
            ``"stay"`` (reward ``stay_reward`` on every step inside a goal zone, no termination;
            with ``stay_reward = 1 - gamma`` the value is the discounted fraction of time spent
            at the goal, in [0, 1]).
        stay_reward: per-step reward inside the goal in ``"stay"`` mode.
        avoid: ``None`` (no avoid set) or ``"random"`` (goal-conditioned modes only): at every reset
            each colour other than the goal joins the env's avoid set with probability
            ``avoid_prob``; entering a zone of an avoid colour ends the episode as a failure
            (reward 0, terminated). The avoid set is the ``"avoid"`` state key.
        avoid_prob: probability that a non-goal colour is avoided (``avoid="random"``).
        yaw_model: ``"table"`` (measured yaw-rate table) or ``"linear"`` (``w = 3 a1``).
        magnetometer: append ``(-0.5 sin th, -0.5 cos th)`` to the agent state.
        lidar_gain: exponential lidar gain.
        zone_radius: the zones' radius (the ``"inside"`` test and the contract's region signal);
            below half the zones' separation, so that at most one colour holds at a time.
        wall_termination: touching a wall ends the episode (``terminated``) with the reward minus
            one, as in DeepLTL's zones (docs/deepltl.md); default: the walls only stop the robot.
        wall: the robot centre's limit on each axis (the walls' inner face minus the robot's
            radius; DeepLTL's zones have their walls farther out than the original's arena).
        wall_sensor: append DeepLTL's wall sensor to the observation: per wall (``+x``, ``-y``,
            ``-x``, ``+y``) ``exp(-d)`` of the robot centre's distance ``d`` to that wall's limit.
        device: torch device of the state.
        seed: seed of the layout sampler.

    Keys (``B`` = batch dims, ``C`` colours, ``Z`` zones per colour, ``N`` bins):
        * ``"observation"`` ``[*B, 5 + C*N]`` float: body-frame acceleration (x, y) / 3, body-frame
          velocity (x, y) / 1.5, yaw rate / 3 (plus the magnetometer pair if enabled), then one
          lidar of N bins per colour in colour order (45 values by default), then the wall sensor
          if enabled.
        * ``"goal"`` ``[*B, C]`` one-hot float (goal-conditioned modes only).
        * ``"avoid"`` ``[*B, C]`` multi-hot float (``avoid="random"`` only; never the goal).
        * ``"inside"`` ``[*B, C]`` bool: robot centre within ``zone_radius`` of a zone of the colour.
        * ``"robot_pos"`` ``[*B, 2]``, ``"robot_heading"`` ``[*B]`` (rad, in [0, 2pi)),
          ``"robot_vel"`` ``[*B, 2]`` (world frame), ``"zone_pos"`` ``[*B, C, Z, 2]``,
          ``"elapsed_steps"`` ``[*B]`` (long).
        * ``"action"`` ``[*B, 2]`` in [-1, 1]: forward force, yaw command.
        * ``"reward"``, ``"done"``, ``"terminated"`` (goal reached, or an avoid zone entered),
          ``"truncated"`` (time limit), each ``[*B, 1]``.

    Reset: a fresh layout by the original rejection scheme. ``env.reset(td, set_state=True)``
    keeps any of ``"robot_pos"``, ``"robot_heading"``, ``"zone_pos"``, ``"goal"``, ``"avoid"`` given in ``td``
    and samples the rest consistently; a ``"_reset"`` mask resets only the masked envs.

    Examples:
        >>> env = ZoneEnv(batch_size=[8], goal="random", seed=0)
        >>> td = env.rollout(50)
        >>> td["observation"].shape, td["next", "inside"].shape
        (torch.Size([8, 50, 45]), torch.Size([8, 50, 4]))
    """

    batch_locked = False
    _supports_set_state = True
    position_key = "robot_pos"  # what the tasks move into the zones
    zone_radius = C.zone_radius

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (),
        *,
        num_bins: int = 10,
        colors: Sequence[str] = ZONE_COLORS,
        zones_per_color: int = 2,
        goal: str | None = None,
        max_steps: int | None = 1000,
        step_penalty: float = 0.0,
        goal_reward: Literal["reach", "stay"] = "reach",
        stay_reward: float = 0.02,
        avoid: Literal["random"] | None = None,
        avoid_prob: float = 0.5,
        yaw_model: Literal["table", "linear"] = "table",
        magnetometer: bool = False,
        lidar_gain: float = 1.0,
        zone_radius: float = C.zone_radius,
        wall_termination: bool = False,
        wall: float = C.wall,
        wall_sensor: bool = False,
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ):
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self._init_goal(goal, colors)
        if yaw_model not in ("table", "linear"):
            raise ValueError(f"yaw_model must be 'table' or 'linear', got {yaw_model!r}")
        if num_bins < 3:
            raise ValueError("num_bins must be >= 3")
        self.num_bins, self.zones_per_color = int(num_bins), int(zones_per_color)
        self.max_steps, self.step_penalty = max_steps, float(step_penalty)
        if goal_reward not in ("reach", "stay"):
            raise ValueError(f"goal_reward must be 'reach' or 'stay', got {goal_reward!r}")
        self.goal_reward, self.stay_reward = goal_reward, float(stay_reward)
        self._init_avoid(avoid, avoid_prob, goal)
        self.yaw_model, self.magnetometer, self.lidar_gain = yaw_model, bool(magnetometer), float(lidar_gain)
        if not 0.0 < zone_radius < C.zone_sep / 2:
            raise ValueError(f"zone_radius must be in (0, {C.zone_sep / 2}) (zones of two colours must not overlap), "
                             f"got {zone_radius!r}")
        self.zone_radius, self.wall_termination = float(zone_radius), bool(wall_termination)
        if not wall > C.robot_init:
            raise ValueError(f"wall must be beyond the robot's start region ({C.robot_init}), got {wall!r}")
        self.wall, self.wall_sensor = float(wall), bool(wall_sensor)
        self.agent_dim = 7 if magnetometer else 5
        self.obs_dim = self.agent_dim + self.num_colors * self.num_bins + (4 if self.wall_sensor else 0)
        self._obs_scale = torch.tensor(C.obs_scale, device=self.device)
        self._make_specs()
        self._set_seed(seed)

    # ----- specs --------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        B, dev = self.batch_size, self.device
        nc, nz = self.num_colors, self.zones_per_color
        state = Composite(
            robot_pos=Bounded(-self.wall, self.wall, shape=(*B, 2), dtype=torch.float32, device=dev),
            robot_heading=Bounded(0.0, 2 * math.pi, shape=B, dtype=torch.float32, device=dev),
            robot_vel=Unbounded(shape=(*B, 2), dtype=torch.float32, device=dev),
            zone_pos=Bounded(-C.zone_init, C.zone_init, shape=(*B, nc, nz, 2), dtype=torch.float32, device=dev),
            elapsed_steps=Unbounded(shape=B, dtype=torch.int64, device=dev),
            shape=B,
            device=dev,
        )
        if self.goal_conditioned:
            state["goal"] = OneHot(nc, shape=(*B, nc), dtype=torch.float32, device=dev)
        if self.avoid is not None:
            state["avoid"] = Binary(nc, shape=(*B, nc), dtype=torch.float32, device=dev)
        obs = state.clone()
        obs["observation"] = Unbounded(shape=(*B, self.obs_dim), dtype=torch.float32, device=dev)
        obs["inside"] = Categorical(2, shape=(*B, nc), dtype=torch.bool, device=dev)
        self.observation_spec = obs
        self.state_spec = state
        self.action_spec = Bounded(-1.0, 1.0, shape=(*B, 2), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32, device=dev)
        self.done_spec = done_spec(B, dev)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator(device=self.device)
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.rng.manual_seed(int(seed))

    # ----- layout sampling ----------------------------------------------------------------------
    def _uniform(self, shape, half: float) -> torch.Tensor:
        return (torch.rand(shape, generator=self.rng, device=self.device) * 2 - 1) * half

    def sample_layout(
        self, n: int, robot_pos: torch.Tensor | None = None, zone_pos: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Draws ``n`` layouts by the original rejection scheme; either part may be given.

        Returns ``(robot_pos [n, 2], zone_pos [n, C, Z, 2])``.
        """
        nc, nz, K = self.num_colors, self.zones_per_color, C.candidates
        robot = robot_pos.clone() if robot_pos is not None else None
        zones = zone_pos.clone() if zone_pos is not None else None
        todo = torch.arange(n, device=self.device)
        out_r = torch.empty(n, 2, device=self.device) if robot is None else robot
        out_z = torch.empty(n, nc * nz, 2, device=self.device) if zones is None else zones.reshape(n, nc * nz, 2)
        for _attempt in range(1000):
            m = todo.numel()
            if m == 0:
                break
            if zones is not None:  # robot against fixed zones
                cand = self._uniform((m, K, 2), C.robot_init)
                zz = out_z[todo]
                ok = (torch.cdist(cand, zz) >= C.robot_sep).all(-1)
                first = ok.to(torch.int8).argmax(-1)
                out_r[todo] = cand[torch.arange(m), first]
                failed = ~ok.any(-1)
            else:
                r = out_r[todo] if robot is not None else self._uniform((m, 2), C.robot_init)
                placed = torch.empty(m, nc * nz, 2, device=self.device)
                failed = torch.zeros(m, dtype=torch.bool, device=self.device)
                for j in range(nc * nz):
                    cand = self._uniform((m, K, 2), C.zone_init)
                    placed[:, j], found = first_clear(cand, r, C.robot_sep, placed[:, :j], C.zone_sep)
                    failed |= ~found
                out_z[todo] = placed
                if robot is None:
                    out_r[todo] = r
            todo = todo[failed]
        if todo.numel():
            raise RuntimeError(
                "could not sample a layout satisfying the separation constraints for the given positions"
            )
        return out_r, out_z.reshape(n, nc, nz, 2)

    # ----- reset / step -------------------------------------------------------------------------
    def _resolve_set_state(self, set_state, tensordict, select_reset_only):
        # TorchRL 0.15 semantics now: state in a reset tensordict is kept only with set_state=True
        # (0.14 honours it implicitly with a FutureWarning, so a partial reset of a stepped
        # tensordict would not draw new layouts).
        if set_state is None:
            set_state = False
        return super()._resolve_set_state(set_state, tensordict, select_reset_only)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        set_state = bool(kwargs.get("set_state"))
        shape = tensordict.batch_size if tensordict is not None else self.batch_size
        flat = math.prod(shape)
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(flat, -1).any(-1)
        idx = torch.arange(flat, device=self.device) if mask is None else mask.nonzero().squeeze(-1)
        n = idx.numel()

        def given(key):
            if not set_state or tensordict is None or key not in tensordict.keys():
                return None
            return tensordict.get(key).reshape(flat, *tensordict.get(key).shape[len(shape):])[idx]

        g_robot, g_zone, g_head, g_goal = given("robot_pos"), given("zone_pos"), given("robot_heading"), given("goal")
        g_avoid = given("avoid")
        if g_robot is not None and g_zone is not None:
            robot, zones = g_robot.to(torch.float32), g_zone.to(torch.float32)
        else:
            robot, zones = self.sample_layout(n, g_robot, g_zone)
        heading = g_head if g_head is not None else torch.rand(n, generator=self.rng, device=self.device) * 2 * math.pi
        state = {
            "robot_pos": robot,
            "robot_heading": torch.remainder(heading.to(torch.float32), 2 * math.pi),
            "robot_vel": torch.zeros(n, 2, device=self.device),
            "zone_pos": zones,
            "elapsed_steps": torch.zeros(n, dtype=torch.int64, device=self.device),
        }
        if self.goal_conditioned:
            state["goal"] = g_goal.to(torch.float32) if g_goal is not None else self._draw_goal(n)
        if self.avoid is not None:
            state["avoid"] = g_avoid.to(torch.float32) if g_avoid is not None else self._draw_avoid(state["goal"])
        zero = torch.zeros(n, 2, device=self.device)
        state.update(self._observe(state, zero, zero, torch.zeros(n, device=self.device)))
        done = torch.zeros(n, 1, dtype=torch.bool, device=self.device)
        state.update(done=done, terminated=done.clone(), truncated=done.clone())
        if mask is not None:
            # scatter the reset envs into a full batch; the others keep their input values
            full = {}
            for key, val in state.items():
                base = tensordict.get(key, None)
                if base is not None:
                    base = base.reshape(flat, *base.shape[len(shape):]).clone()
                else:
                    base = torch.zeros(flat, *val.shape[1:], dtype=val.dtype, device=self.device)
                base[idx] = val
                full[key] = base
            state = full
        out = TensorDict(state, batch_size=[flat], device=self.device)
        return out.reshape(shape)

    def _observe(self, state: dict, acc_body: torch.Tensor, vel_body: torch.Tensor, w: torch.Tensor) -> dict:
        pos, heading, zones = state["robot_pos"], state["robot_heading"], state["zone_pos"]
        agent = torch.cat([acc_body, vel_body, w[..., None]], -1) / self._obs_scale
        if self.magnetometer:
            agent = torch.cat([agent, -0.5 * torch.sin(heading)[..., None], -0.5 * torch.cos(heading)[..., None]], -1)
        lidar = pseudo_lidar(pos, heading, zones, self.num_bins, self.lidar_gain)
        dist = (zones - pos[..., None, None, :]).norm(dim=-1).amin(-1)
        parts = [agent, lidar.flatten(-2)]
        if self.wall_sensor:  # DeepLTL's order: x to +wall, y to -wall, x to -wall, y to +wall
            x, y, w = pos[..., 0], pos[..., 1], self.wall
            parts.append(torch.exp(-torch.stack([(x - w).abs(), (y + w).abs(), (x + w).abs(), (y - w).abs()], -1)))
        return {
            "observation": torch.cat(parts, -1),
            "inside": dist <= self.zone_radius,
        }

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        pos, vel = tensordict["robot_pos"], tensordict["robot_vel"]
        theta = tensordict["robot_heading"]
        action = tensordict["action"].clamp(-1.0, 1.0)
        w = yaw_rate(action[..., 1], self.yaw_model)
        mid = theta + 0.5 * C.dt * w
        force = C.accel * (action[..., 0] / C.force_sat).clamp(-1.0, 1.0)
        acc = force[..., None] * torch.stack([torch.cos(mid), torch.sin(mid)], -1)
        new_vel = C.alpha * vel + C.beta * acc
        new_pos = pos + C.gamma * vel + C.delta * acc
        # walls: clamp the position and zero the outward velocity component
        hit_hi, hit_lo = new_pos >= self.wall, new_pos <= -self.wall
        new_pos = new_pos.clamp(-self.wall, self.wall)
        new_vel = torch.where((hit_hi & (new_vel > 0)) | (hit_lo & (new_vel < 0)), 0.0, new_vel)
        new_theta = torch.remainder(theta + C.dt * w, 2 * math.pi)
        c, s = torch.cos(new_theta), torch.sin(new_theta)

        def body(v):
            return torch.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], -1)

        steps = tensordict["elapsed_steps"] + 1
        state = {
            "robot_pos": new_pos,
            "robot_heading": new_theta,
            "robot_vel": new_vel,
            "zone_pos": tensordict["zone_pos"],
            "elapsed_steps": steps,
        }
        state.update(self._observe(state, body((new_vel - vel) / C.dt), body(new_vel), w))
        if self.goal_conditioned:
            goal = tensordict["goal"]
            state["goal"] = goal
            at_goal = goal_outcome(state["inside"], goal)
            if self.goal_reward == "reach":
                reached = at_goal
                reward = at_goal.to(torch.float32) - self.step_penalty * (~at_goal).to(torch.float32)
            else:  # no termination: a reward on every step inside (scaled so V stays in [0, 1])
                reached = torch.zeros_like(at_goal)
                reward = self.stay_reward * at_goal.to(torch.float32) - self.step_penalty * (~at_goal).to(torch.float32)
            if self.avoid is not None:
                avoid = tensordict["avoid"]
                state["avoid"] = avoid
                failed = (state["inside"] & (avoid > 0.5)).any(-1, keepdim=True) & ~at_goal
                reward = torch.where(failed, torch.zeros_like(reward), reward)
                reached = reached | failed
        else:
            reached = torch.zeros((*steps.shape, 1), dtype=torch.bool, device=self.device)
            reward = torch.zeros((*steps.shape, 1), device=self.device)
        if self.wall_termination:  # DeepLTL's walls: the episode ends with -1
            crashed = (hit_hi | hit_lo).any(-1, keepdim=True)
            reward = torch.where(crashed, -1.0, reward)
            reached = reached | crashed
        time_out = torch.zeros_like(reached) if self.max_steps is None else (steps >= self.max_steps)[..., None]
        state.update(self._outcome(reached, reward, time_out))
        return TensorDict(state, batch_size=tensordict.batch_size, device=self.device)

    @property
    def observation_blocks(self) -> tuple[int, int, int]:
        """``(offset, groups, size)``: after the first ``offset`` features, the observation is one
        block of ``size`` features per region (its lidar), in region order. The optional piece of a
        goal env that lets skill networks read the goal's block (``SkillLibrary`` ``goal_select``)."""
        return self.agent_dim, self.num_colors, self.num_bins

    @property
    def inside_value(self) -> float:
        """The goal block's peak value while the robot is inside a region (the lidar at the zone's
        radius): an optional goal-env piece, the skills' ``inside_threshold``."""
        return math.exp(-self.lidar_gain * self.zone_radius)

    @property
    def contract(self):
        """This env's :class:`~torchrl_stl.envs.EnvContract`: the registered ``"zones"`` one, or for
        other colours the same with these regions."""
        from .contract import get_env

        registered = get_env("zones")
        if registered.regions == tuple(self.colors) and self.zone_radius == C.zone_radius:
            return registered
        return zones_contract(colors=self.colors, radius=self.zone_radius)

    def brake_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """An action that stops the robot where it is (``[*B, 2]``).

        Reverse force along the heading against the forward speed (full above 0.3 m/s,
        proportional below), while turning the heading's axis onto the velocity's line so that
        the reverse force also removes the sideways drift (the point robot can only push along
        its heading; without the turn, sideways speed decays with the 0.52 s damping alone).
        """
        vel, th = tensordict["robot_vel"], tensordict["robot_heading"]
        c, s = torch.cos(th), torch.sin(th)
        v_fwd = vel[..., 0] * c + vel[..., 1] * s
        v_lat = -vel[..., 0] * s + vel[..., 1] * c
        a0 = -C.force_sat * (v_fwd / 0.3).clamp(-1.0, 1.0)
        # angle of the velocity line in the body frame, folded into (-pi/2, pi/2]
        psi = torch.atan(v_lat / v_fwd.abs().clamp_min(1e-6)) * torch.where(v_fwd < 0, -1.0, 1.0)
        moving = vel.norm(dim=-1) > 0.05
        a1 = torch.where(moving, (6.0 * psi).clamp(-1.0, 1.0), torch.zeros_like(psi))
        return torch.stack([a0, a1], -1)

    def retreat_action(self, tensordict: TensorDictBase, colors: torch.Tensor) -> torch.Tensor:
        """An action that moves the robot straight away from the nearest zone of ``colors`` (``[*B, 2]``).

        ``colors`` is a ``[*B, C]`` mask of the colours to get away from (rows without any get a
        zero action). The point robot pushes along its heading only, so it pushes forward when the
        escape direction is ahead of it and backward when it is behind, turning the heading's axis
        onto the escape line. The execution's value shield uses it as its safe action.
        """
        pos, th, zones = tensordict["robot_pos"], tensordict["robot_heading"], tensordict["zone_pos"]
        colors = torch.as_tensor(colors, device=pos.device) > 0.5
        dist = (pos[..., None, None, :] - zones).norm(dim=-1)                          # [*B, C, Z]
        dist = torch.where(colors[..., None], dist, torch.full_like(dist, float("inf")))
        flat = dist.flatten(-2).argmin(-1)                                               # [*B]
        nearest = zones.flatten(-3, -2).gather(-2, flat[..., None, None].expand(*flat.shape, 1, 2))[..., 0, :]
        away = pos - nearest
        phi = torch.remainder(torch.atan2(away[..., 1], away[..., 0]) - th + math.pi, 2 * math.pi) - math.pi
        ahead = phi.abs() <= math.pi / 2
        turn = torch.where(ahead, phi, torch.remainder(phi, 2 * math.pi) - math.pi)   # fold onto the back
        a0 = torch.where(ahead, C.force_sat, -C.force_sat) * torch.ones_like(phi)
        action = torch.stack([a0, (6.0 * turn).clamp(-1.0, 1.0)], -1)
        return torch.where(colors.any(-1, keepdim=True), action, torch.zeros_like(action))

    # ----- rendering ----------------------------------------------------------------------------
    def render(self, tensordict: TensorDictBase, *, index: int = 0, trail=None, mode: str = "rgb_array"):
        """Top-down picture of env ``index`` of ``tensordict``: an RGB array (``[H, W, 3]`` uint8)
        or, with ``mode="figure"``, a matplotlib figure. See :func:`torchrl_stl.envs.zone_drawing.plot_zones`."""
        td = tensordict.reshape(-1)[index] if tensordict.batch_dims else tensordict
        fig = plot_zones(td["zone_pos"], td["robot_pos"], td["robot_heading"], colors=self.colors, trail=trail)
        return fig if mode == "figure" else figure_to_rgb(fig)


# ----- its contract ------------------------------------------------------------------------------
def _make_zones(batch: int, *, seed: int, device="cpu", **kwargs):
    return ZoneEnv([batch], goal=None, max_steps=None, seed=seed, device=device, **kwargs)


def _make_zones_goal(batch: int, *, goal, max_steps, seed: int, device="cpu", **kwargs):
    return ZoneEnv([batch], goal=goal, max_steps=max_steps, seed=seed, device=device, **kwargs)


def zones_contract(*, colors=ZONE_COLORS, radius: float = ZoneConstants.zone_radius):
    """ZoneEnv's contract: regions = the zone colours, region ``c`` holds while the robot's centre
    is within ``radius`` of a zone of colour ``c`` (the env's own ``"inside"`` test)."""
    from functools import partial

    from .contract import EnvContract

    return EnvContract(
        "zones", tuple(colors), make_env=_make_zones, make_goal_env=_make_zones_goal,
        region_signal=DiscSignal("robot_pos", radius), hold_action=brake_with_env, retreat_action=retreat_with_env,
        position="robot_pos", layout=zone_layout,
        draw=partial(draw_zones, arena=2.4, zone_radius=radius),
        defaults={"tau": 100, "horizon": 24, "batch": 100, "on_reach": "continue", "shield": None,
                  "skill_max_steps": 500, "eps_reach": 0.9, "eps_avoid": 0.2},
        picture={"arena": 2.4, "zone_radius": radius, "heading": True})
