"""ManiSkillZonesEnv: the TorchRL env over the ManiSkill push task (keys mirroring ZoneEnv's)."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, OneHot, Unbounded

from ...seeding import derive_seed
from .._specs import done_spec
from ..zone_task import ZoneTaskEnv, goal_outcome
from .layout import SHARED_DIM, WORKSPACE, ZONE_BLOCK, detour_features, features_of
from .task import _SENSORS, ENV_ID_TWO_CAMERAS, ZONE_COLORS, ZONE_RADIUS, make_maniskill_env

__all__ = ["ManiSkillZonesEnv"]

class ManiSkillZonesEnv(ZoneTaskEnv):
    """TorchRL env over ``PushCubeToZones-v1``, batch ``[num_envs]``, keys mirroring ZoneEnv's.

    Keys: ``"observation"`` (see ``obs``), ``"goal"`` (one-hot ``[N, 4]``, goal-conditioned modes),
    ``"inside"`` (the cube in each disc), ``"cube_pos"`` ``[N, 2]``, ``"zone_pos"`` ``[N, 4, 1, 2]``
    (one zone per colour, ZoneEnv's layout), ``"tcp_pos"`` ``[N, 3]``, ``"reward"`` (1 when the cube
    enters the goal disc, terminal), ``"done"``, ``"terminated"``, ``"truncated"`` (the time limit).

    The action is the end-effector's Cartesian move in ``[-1, 1]`` (times ``action_scale`` x 10 cm
    per control step, ManiSkill's ``pd_ee_delta_pos``) with the gripper held closed (a pusher):
    ``control="planar"`` (default) moves ``(dx, dy)`` while a servo holds the gripper at
    ``push_height`` (it descends there in the first steps of an episode, straight down: moves in the
    plane wait until it is within ``descend_margin`` of that height); ``control="xyz"`` moves
    ``(dx, dy, dz)``.

    Args:
        num_envs: parallel envs of the ManiSkill env itself (1 on the CPU backend).

    Keyword Args:
        goal: ``None``, ``"random"`` or a colour name, as in ZoneEnv.
        seed: reset seed.
        obs: ``"features"`` (default, 24 values: :data:`FEATURES` (16) then, per colour, the
            zone centre minus the cube centre (2)) or ``"state"`` (ManiSkill's flat state).
        action_scale: fraction of the controller's 10 cm range one unit of action moves.
        pixels: also observe ``"pixels"`` (the policy camera's RGB, ``image_size`` squared, uint8,
            from :data:`POLICY_CAMERA`; ManiSkill's ``obs_mode="rgb"``; about 30 frames/s whatever the
            size with a CPU Vulkan driver, see docs/RESULTS.md) and ``"proprio"`` (the gripper's
            position and velocity, ``[N, 6]``: what a pixel-based skill may read besides the image).
        image_size: side of the square policy-camera image, pixels (``pixels=True``).
        second_camera: ``pixels=True``: also observe ``"pixels_corner"``, the same size of image from
            :data:`CORNER_CAMERA` (a second sensor; rendering costs about as much again).
        relay: goal-conditioned modes: when the goal is reached the episode goes on with a new goal
            (a disc the cube is not in; reward 1 on that step, not terminated) and a new avoid set,
            as skills are chained in a SkillEnv (data collection for the pixel skill).
        control: ``"planar"`` or ``"xyz"``.
        push_height: gripper (TCP) height of planar control, metres above the table.
        max_episode_steps: time limit (``None``: the registered 100; ``0``: none).
        avoid: ``None`` (no avoid set) or ``"random"`` (goal-conditioned modes only), as in ZoneEnv:
            at every reset each colour other than the goal joins the avoid set with probability
            ``avoid_prob`` (state key ``"avoid"``, ``[N, 4]`` multi-hot; kept from the tensordict
            with ``set_state=True``; :meth:`set_avoid` changes it); the cube centre entering a disc
            of an avoided colour ends the episode as a failure (reward 0, terminated).
        avoid_prob: probability that a non-goal colour is avoided (``avoid="random"``).
        workspace: ``None`` (default), ``True`` (the box :data:`WORKSPACE`) or a box ``(x_min,
            x_max, y_min, y_max)``: the cube leaving it, or falling off the table, is reported as
            ``"lost"`` (``[N, 1]`` bool) and, in goal-conditioned modes, ends the episode as a
            failure (reward 0, terminated): a cube the gripper can no longer push back.
        (others go to :func:`make_maniskill_env`).
    """

    _supports_set_state = True
    position_key = "cube_pos"  # what the tasks move into the zones
    zone_radius = ZONE_RADIUS

    def __init__(self, num_envs: int = 1, *, goal: str | None = None, seed: int | None = 0, obs: str = "features",
                 action_scale: float = 0.5, control: str = "planar", push_height: float = 0.015, pixels: bool = False,
                 avoid: str | None = None, avoid_prob: float = 0.5, workspace=None, image_size: int = 64,
                 relay: bool = False, second_camera: bool = False, **kwargs):
        if obs not in ("features", "state"):
            raise ValueError(f"obs must be 'features' or 'state', got {obs!r}")
        if pixels:
            if obs != "features":
                raise ValueError("pixels=True renders the camera instead of ManiSkill's state vector: use obs='features'")
            if int(image_size) < 16:
                raise ValueError(f"image_size must be >= 16 pixels, got {image_size}")
            kwargs["obs_mode"] = "rgb"
            cams = dict(kwargs.pop("sensor_configs", None) or {})
            cams.setdefault("width", int(image_size))
            cams.setdefault("height", int(image_size))
            kwargs["sensor_configs"] = cams
            if second_camera:
                kwargs["env_id"] = ENV_ID_TWO_CAMERAS
        elif second_camera:
            raise ValueError("second_camera=True is a second image: it needs pixels=True")
        if relay and goal is None:
            raise ValueError("relay=True needs a goal-conditioned env (goal='random' or a colour)")
        self.pixels, self.image_size, self.relay = bool(pixels), int(image_size), bool(relay)
        self.pixel_keys = (("pixels", "pixels_corner") if second_camera else ("pixels",)) if pixels else ()
        if control not in ("planar", "xyz"):
            raise ValueError(f"control must be 'planar' or 'xyz', got {control!r}")
        self.control, self.push_height = control, float(push_height)
        self._env = make_maniskill_env(num_envs, **kwargs)
        self.raw = self._env.unwrapped
        device = self.raw.device
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self._init_goal(goal, ZONE_COLORS)
        self._init_avoid(avoid, avoid_prob, goal)
        if workspace is True:
            workspace = WORKSPACE
        if workspace is not None:
            workspace = tuple(float(v) for v in workspace)
            if len(workspace) != 4 or workspace[0] >= workspace[1] or workspace[2] >= workspace[3]:
                raise ValueError(f"workspace must be True or (x_min, x_max, y_min, y_max), got {workspace}")
        self.workspace = workspace
        self._seed, self.obs_mode, self.action_scale = seed, obs, float(action_scale)
        self.rng = torch.Generator().manual_seed(0 if seed is None else int(seed))
        # ManiSkill seeds NumPy, which takes 32 bits: a larger seed goes in as a child of it
        raw_obs, _ = self._env.reset(seed=seed if seed is None or int(seed) < 2**32 else derive_seed(int(seed)))
        self.obs_dim = SHARED_DIM + ZONE_BLOCK * self.num_colors if obs == "features" else raw_obs.shape[-1]
        # goal-position skills read the shared features and the goal's zone block (SkillLibrary)
        self.goal_select = (SHARED_DIM, self.num_colors, ZONE_BLOCK) if obs == "features" else None
        self.shared_dim = SHARED_DIM if obs == "features" else None
        B, C = self.batch_size, self.num_colors
        spec = Composite(
            observation=Unbounded(shape=(*B, self.obs_dim), dtype=torch.float32, device=device),
            inside=Categorical(2, shape=(*B, C), dtype=torch.bool, device=device),
            cube_pos=Unbounded(shape=(*B, 2), dtype=torch.float32, device=device),
            zone_pos=Unbounded(shape=(*B, C, 1, 2), dtype=torch.float32, device=device),
            tcp_pos=Unbounded(shape=(*B, 3), dtype=torch.float32, device=device),
            shape=B, device=device,
        )
        if goal is not None:
            spec["goal"] = OneHot(C, shape=(*B, C), dtype=torch.float32, device=device)
        if avoid is not None:
            spec["avoid"] = Binary(C, shape=(*B, C), dtype=torch.float32, device=device)
        if workspace is not None:
            spec["lost"] = Categorical(2, shape=(*B, 1), dtype=torch.bool, device=device)
        if self.pixels:
            for key in self.pixel_keys:
                shape = raw_obs["sensor_data"][_SENSORS[key]]["rgb"].shape[1:]
                spec[key] = Bounded(0, 255, shape=(*B, *shape), dtype=torch.uint8, device=device)
            spec["proprio"] = Unbounded(shape=(*B, 6), dtype=torch.float32, device=device)
        self.observation_spec = spec
        self.action_dim = 2 if control == "planar" else 3
        self.action_spec = Bounded(-1.0, 1.0, shape=(*B, self.action_dim), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32, device=device)
        self.done_spec = done_spec(B, device)
        self._goal = self._draw_goal(num_envs)
        self._avoid = self._draw_avoid(self._goal)

    def is_lost(self, cube_xyz: torch.Tensor, box: tuple | None = None) -> torch.Tensor:
        """``[N, 1]`` bool: the cube (``[N, 3]`` centre) is outside the box (default: this env's
        workspace) or below the table top (all false without a box)."""
        box = self.workspace if box is None else box
        if box is None:
            return torch.zeros((cube_xyz.shape[0], 1), dtype=torch.bool, device=cube_xyz.device)
        x0, x1, y0, y1 = box
        x, y = cube_xyz[:, 0], cube_xyz[:, 1]
        out = (x < x0) | (x > x1) | (y < y0) | (y > y1) | (cube_xyz[:, 2] < 0.0)
        return out[:, None]

    def out_of_workspace(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[N]`` bool: the cube is outside this env's workspace box (:data:`WORKSPACE` without
        one) or below the table top, now (the current simulator state; ``tensordict`` is the
        step's output, for the interface of ``evaluate_skills``)."""
        return self.is_lost(self.raw.obj.pose.p, self.workspace or WORKSPACE).reshape(-1)

    def config(self) -> dict:
        """Keyword arguments that rebuild this env's observation and action semantics."""
        return {"obs": self.obs_mode, "action_scale": self.action_scale, "control": self.control,
                "push_height": self.push_height}

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed
        if seed is not None:
            self.rng.manual_seed(int(seed))

    def features(self) -> torch.Tensor:
        """The ``"features"`` observation of the current state, ``[N, 24]``."""
        raw = self.raw
        tcp, cube = raw.agent.tcp.pose.p, raw.obj.pose.p
        q = raw.obj.pose.q  # wxyz; the cube's yaw modulo its 90-degree symmetry
        yaw = torch.atan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
        scene = torch.cat([cube, torch.sin(4 * yaw)[:, None], torch.cos(4 * yaw)[:, None],
                           raw.obj.linear_velocity[:, :2], raw.zone_positions().flatten(1)], -1)
        return features_of(tcp, raw.agent.tcp.linear_velocity, scene)

    def _observe(self, obs, info) -> dict:
        raw = self.raw
        flat = self.features() if self.obs_mode == "features" else obs
        out = {
            "observation": flat.to(torch.float32).reshape(*self.batch_size, -1),
            "inside": info["in_zone"].reshape(*self.batch_size, -1),
            "cube_pos": raw.obj.pose.p[..., :2].reshape(*self.batch_size, 2),
            "zone_pos": raw.zone_positions().reshape(*self.batch_size, len(self.colors), 1, 2),
            "tcp_pos": raw.agent.tcp.pose.p.reshape(*self.batch_size, 3),
        }
        if self.goal_conditioned:
            out["goal"] = self._goal.clone()
        if self.avoid is not None:
            out["avoid"] = self._avoid.clone()
        if self.workspace is not None:
            out["lost"] = self.is_lost(raw.obj.pose.p).reshape(*self.batch_size, 1)
        if self.pixels:
            for key in self.pixel_keys:
                out[key] = obs["sensor_data"][_SENSORS[key]]["rgb"].reshape(*self.batch_size, *self._pixel_shape)
            out["proprio"] = torch.cat([raw.agent.tcp.pose.p, raw.agent.tcp.linear_velocity], -1).to(
                torch.float32).reshape(*self.batch_size, 6)
        return out

    @property
    def _pixel_shape(self):
        return self.observation_spec["pixels"].shape[len(self.batch_size):]

    def _resolve_set_state(self, set_state, tensordict, select_reset_only):
        return super()._resolve_set_state(bool(set_state), tensordict, select_reset_only)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Resets (all envs, or the ``"_reset"`` mask); with ``set_state=True`` a ``"goal"`` (and an
        ``"avoid"``) in the tensordict is kept (the layout is always drawn by ManiSkill)."""
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1)
        # every reset is seeded from this env's generator: ManiSkill then draws the layout under a
        # forked torch RNG, so episodes follow the env seed and not the process's global RNG
        if self._seed is not None:
            self.rng.manual_seed(int(self._seed))
            self._seed = None
        seed = int(torch.randint(2**31 - 1, (1,), generator=self.rng))
        if mask is None or bool(mask.all()):
            obs, info = self._env.reset(seed=seed)
            self._goal = self._draw_goal(self.batch_size[0])
            idx = None
        else:
            idx = mask.nonzero().squeeze(-1)
            obs, info = self._env.reset(seed=seed, options={"env_idx": idx})
            self._goal[idx] = self._draw_goal(idx.numel())
        given = kwargs.get("set_state") and tensordict is not None
        if given and "goal" in tensordict.keys() and self.goal_conditioned:
            self._goal = tensordict.get("goal").reshape(*self.batch_size, -1).float().to(self.device)
        if self.avoid is not None:
            if given and "avoid" in tensordict.keys():
                self._avoid = tensordict.get("avoid").reshape(*self.batch_size, -1).float().to(self.device)
            elif idx is None:
                self._avoid = self._draw_avoid(self._goal)
            else:
                self._avoid[idx] = self._draw_avoid(self._goal[idx])
        info = self.raw.evaluate()
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict({**self._observe(obs, info), "done": done, "terminated": done.clone(),
                           "truncated": done.clone()}, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        move = tensordict["action"].reshape(*self.batch_size, self.action_dim).clamp(-1, 1) * self.action_scale
        if self.control == "planar":  # servo the height: the delta that lands on push_height, clipped
            z = self.raw.agent.tcp.pose.p[:, 2:3].to(move.device)
            # first down, then across: a gripper that moves in the plane while it descends from its rest
            # pose can land on top of the cube and drag it along (it then never reaches push_height)
            move = torch.where(z > self.push_height + self.descend_margin, torch.zeros_like(move), move)
            move = torch.cat([move, ((self.push_height - z) / 0.1).clamp(-1, 1)], -1)
        grip = torch.full((*self.batch_size, 1), -1.0, device=move.device)  # closed
        obs, _, _, truncated, info = self._env.step(torch.cat([move, grip], -1))
        out = self._observe(obs, info)
        B = self.batch_size
        if self.goal_conditioned:
            reached = goal_outcome(out["inside"], self._goal)
            reward = reached.float()
            failed = torch.zeros_like(reached)
            if self.avoid is not None:
                failed |= (out["inside"] & (self._avoid > 0.5)).any(-1, keepdim=True)
            if self.workspace is not None:
                failed |= out["lost"]
            failed &= ~reached
            if self.relay:  # the next goal (and avoid set) where this one was reached; the episode goes on
                out = self._relay(out, reached)
                reached = torch.zeros_like(reached)
            reached = reached | failed  # a failure ends the episode too, with reward 0
        else:
            reached = torch.zeros((*B, 1), dtype=torch.bool, device=self.device)
            reward = reached.float()
        out.update(self._outcome(reached, reward, torch.as_tensor(truncated, device=self.device).reshape(*B, 1)))
        return TensorDict(out, batch_size=B, device=self.device)

    def _relay(self, out: dict, reached: torch.Tensor) -> dict:
        """``relay=True``: where the goal was reached (``[N, 1]``), a new goal (a disc the cube is not
        in) and, with ``avoid``, a new avoid set (never a disc the cube is in); written to ``out``, the
        step's observation, so the next action already sees them (a skill chain, as in a SkillEnv)."""
        rows = reached.reshape(-1).nonzero().squeeze(-1)
        if rows.numel() == 0:
            return out
        goal, avoid = self.next_task(out["inside"][rows], self.rng)
        self._goal[rows] = goal
        out["goal"] = self._goal.clone()
        if avoid is not None:
            self._avoid[rows] = avoid
            out["avoid"] = self._avoid.clone()
        return out

    def set_goal(self, goal: torch.Tensor) -> None:
        """Changes the goal (one-hot ``[N, 4]``) without touching the scene: the next skill of a chain."""
        if not self.goal_conditioned:
            raise RuntimeError("set_goal needs a goal-conditioned env (goal='random' or a colour)")
        self._goal = goal.reshape(*self.batch_size, -1).float().to(self.device).clone()

    def set_avoid(self, avoid: torch.Tensor) -> None:
        """Changes the avoid set (multi-hot ``[N, 4]``) without touching the scene (``avoid="random"``)."""
        if self.avoid is None:
            raise RuntimeError("set_avoid needs an env with avoid='random'")
        self._avoid = avoid.reshape(*self.batch_size, -1).float().to(self.device).clone()

    descend_margin: float = 0.01
    """Planar control: while the gripper is more than this (m) above ``push_height`` (descending from
    its rest pose) the action's move in the plane is ignored."""
    detour_clearance: float = 0.08
    """How close to an avoided disc's centre (m) a straight push may pass: the disc's radius plus 3 cm."""
    detour_pass: float = 0.10
    """How far from that centre (m) the detour's waypoint lies (discs are at least 13 cm apart)."""

    def detour_observation(self, tensordict: TensorDictBase, goal: torch.Tensor, avoid: torch.Tensor) -> torch.Tensor:
        """The observation a push skill should act on to take the cube around avoided discs (SkillEnv ``detour``).

        The goal colour's block (disc centre minus cube centre) is rewritten to point at
        :func:`~torchrl_stl.envs.zone_task.detour_target` (``detour_clearance``, ``detour_pass``):
        the disc itself where the straight push keeps clear of every avoided disc, else a waypoint
        beside the first one in the way. Skills conditioned on goal positions (the hindsight-trained
        push skills) then push there. Only with ``obs="features"``; other observations are returned as they are.
        """
        return detour_features(tensordict, goal, avoid, goal_select=self.goal_select,
                               clearance=self.detour_clearance, pass_radius=self.detour_pass)

    @property
    def contract(self):
        """This env's :class:`~torchrl_stl.envs.EnvContract` (the registered ``"maniskill"`` one)."""
        from ..contract import get_env

        return get_env("maniskill")

    def brake_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The action that holds the end effector where it is (SkillEnv ``on_reach="hold"``)."""
        return torch.zeros((*self.batch_size, self.action_dim), device=self.device)

    def render_rgb(self, path: str | None = None):
        """The render camera's view of env 0 (``[H, W, 3]`` uint8); written as PNG to ``path`` if given
        (then the path is returned). Needs a Vulkan device that renders (Mesa lavapipe does)."""
        img = self.raw.render_rgb_array()
        if img is None:
            raise RuntimeError("ManiSkill returned no render-camera image")
        img = img[0].cpu().numpy()
        if path is None:
            return img
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        plt.imsave(path, img)
        return path

    def place_cube(self, xy: torch.Tensor) -> None:
        """Moves the cube to ``xy`` ``[N, 2]`` (tests and demos)."""
        from mani_skill.utils.structs import Pose

        p = self.raw.obj.pose.p.clone()
        p[:, :2] = xy.to(p.device)
        self.raw.obj.set_pose(Pose.create_from_pq(p=p, q=self.raw.obj.pose.q))

    def close(self, *, raise_if_closed: bool = True):
        if not getattr(self, "is_closed", False):
            self._env.close()
        super().close(raise_if_closed=raise_if_closed)
