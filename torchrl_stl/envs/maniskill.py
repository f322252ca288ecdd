"""ManiSkill3 push-to-zones: the paper's manipulation experiment (optional: ``torchrl-stl[maniskill]``).

``PushCubeToZones-v1``: a Panda arm pushes a cube on a table; four coloured, collision-free discs
(red, green, yellow, blue) lie on the table at random, separated places. ``evaluate()`` reports
``in_zone`` (bool ``[num_envs, 4]``: the cube's centre within a disc) and the disc positions.

:class:`ManiSkillZonesEnv` is a native TorchRL env over it, with the keys of
:class:`~torchrl_stl.envs.ZoneEnv` (``observation``, ``goal``, ``inside``, positions). Nothing here is
imported by ``import torchrl_stl``; importing this module needs ManiSkill and a Vulkan driver
(see docs/maniskill-notes.md and the Makefile's ``vulkan`` step).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, OneHot, Unbounded

from ..modules.skills import with_goal_block
from ._specs import done_spec
from .zone_task import ZoneTaskEnv, detour_target, first_clear, goal_outcome

__all__ = ["ZONE_COLORS", "ZONE_RADIUS", "ENV_ID", "FEATURES", "WORKSPACE", "POLICY_CAMERA", "register",
           "make_maniskill_env", "detour_features", "detour_on", "features_of", "scene_of", "SCENE_DIM",
           "POLICY_FOV", "CORNER_CAMERA", "CAMERAS", "ENV_ID_TWO_CAMERAS", "policy_camera_pixels", "scene_noise",
           "with_scene_error",
           "ManiSkillZonesEnv"]

ZONE_COLORS = ("red", "green", "yellow", "blue")
# The policy camera (eye, target), table frame: beside the table (+y), 65 cm up. Chosen by measured
# visibility over pushes (docs/RESULTS.md, "ManiSkill from pixels"): the arm hides the cube in 8% of the
# frames from here, against 20% from the earlier view over the far corner.
POLICY_CAMERA = ([-0.06, 0.5, 0.65], [-0.06, 0.0, 0.0])
POLICY_FOV = 0.9  # its vertical field of view, radians
# The second camera of ``second_camera=True`` (same field of view): over the far corner, opposite the arm.
# Over chained pushes the policy camera misses the cube in 12% of the frames of a push, the two together
# in 0.1% (benchmarks/pixel_second_camera.py).
CORNER_CAMERA = ([0.3, 0.22, 0.5], [-0.02, 0.0, 0.0])
CAMERAS = {"pixels": POLICY_CAMERA, "pixels_corner": CORNER_CAMERA}  # observation key -> (eye, target)
_SENSORS = {"pixels": "base_camera", "pixels_corner": "corner_camera"}  # observation key -> ManiSkill sensor
_RGBA = {"red": (0.85, 0.15, 0.15, 1), "green": (0.15, 0.7, 0.2, 1), "yellow": (0.9, 0.8, 0.1, 1),
         "blue": (0.15, 0.35, 0.85, 1)}
# The cube: magenta, a colour of no disc, of neither the wooden table nor the grey and white gripper
# (a white cube, as before, is a 3-pixel speck that the camera cannot tell from the fingers)
CUBE_RGBA = (0.85, 0.1, 0.85, 1.0)
ENV_ID = "PushCubeToZones-v1"
ENV_ID_TWO_CAMERAS = "PushCubeToZonesTwoCameras-v1"  # the same task with the corner camera as a second sensor
ZONE_RADIUS = 0.05
TCP_START_XY = (0.012, 0.038)  # the Panda's rest pose puts the gripper about here, 18 cm up
_REGISTERED = False


def register() -> None:
    """Defines and registers ``PushCubeToZones-v1`` with ManiSkill (idempotent)."""
    global _REGISTERED
    if _REGISTERED:
        return
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    import mani_skill.envs  # noqa: F401  (registers the stock tasks)
    import numpy as np
    import sapien
    from mani_skill.envs.tasks.tabletop.push_cube import PushCubeEnv
    from mani_skill.utils.building import actors
    from mani_skill.utils.registration import register_env
    from mani_skill.utils.structs import Pose
    from transforms3d.euler import euler2quat

    @register_env(ENV_ID, max_episode_steps=100)
    class PushCubeToZonesEnv(PushCubeEnv):
        """PushCube with four coloured target discs instead of one goal region."""

        zone_radius = ZONE_RADIUS
        zone_sep = 2 * ZONE_RADIUS + 0.03  # discs never overlap
        cube_clear = ZONE_RADIUS + 0.04  # the cube never starts in (or touching) a disc
        # Boxes (x_min, x_max, y_min, y_max) in the table frame, the robot base at x = -0.615. At the
        # pushing height the gripper reaches x ~ 0.13 at most, so discs and cube stay where the
        # gripper can get to every side of the cube: disc centres x <= 0.08, cube start x <= 0.06.
        zone_box = (-0.24, 0.08, -0.2, 0.2)
        cube_box = (-0.16, 0.06, -0.1, 0.1)
        cube_clear_tcp = 0.07  # the gripper starts above (0.01, 0.04): no cube right under it

        def _load_scene(self, options: dict):
            super()._load_scene(options)  # table, cube, and PushCube's own target (hidden below)
            for entity in self.obj._objs:  # PushCube's cube is blue, like a disc: give it its own colour
                body = entity.find_component_by_type(sapien.render.RenderBodyComponent)
                for shape in body.render_shapes:
                    for part in getattr(shape, "parts", [shape]):
                        part.material.set_base_color(list(CUBE_RGBA))
            self.zones = [
                actors.build_cylinder(self.scene, radius=self.zone_radius, half_length=1e-4,
                                      color=np.array(_RGBA[c]), name=f"zone_{c}", body_type="kinematic",
                                      add_collision=False, initial_pose=sapien.Pose(p=[0, 0, 1e-3]))
                for c in ZONE_COLORS
            ]

        def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
            super()._initialize_episode(env_idx, options)
            with torch.device(self.device):
                b = len(env_idx)
                # the cube in cube_box (PushCube's own draw is replaced), not right under the gripper
                p = self.obj.pose.p[env_idx].clone()
                start = torch.tensor(TCP_START_XY)
                lo, hi = torch.tensor(self.cube_box[0::2]), torch.tensor(self.cube_box[1::2])
                bad = torch.ones(b, dtype=torch.bool)
                for _ in range(100):
                    p[bad, :2] = lo + torch.rand(int(bad.sum()), 2) * (hi - lo)
                    bad = (p[:, :2] - start).norm(dim=-1) < self.cube_clear_tcp
                    if not bool(bad.any()):
                        break
                self.obj.set_pose(Pose.create_from_pq(p=p, q=self.obj.pose.q[env_idx]))
                hidden = torch.zeros(b, 3)
                hidden[:, 2] = -1.0  # PushCube's single target is not part of this task
                self.goal_region.set_pose(Pose.create_from_pq(p=hidden))
                cube = self.obj.pose.p[env_idx, :2]
                zlo, zhi = torch.tensor(self.zone_box[0::2]), torch.tensor(self.zone_box[1::2])
                placed = torch.zeros(b, len(ZONE_COLORS), 2)
                for j in range(len(ZONE_COLORS)):
                    for _ in range(200):
                        cand = zlo + torch.rand(b, 64, 2) * (zhi - zlo)
                        chosen, found = first_clear(cand, cube, self.cube_clear, placed[:, :j], self.zone_sep)
                        if bool(found.all()):
                            break
                    placed[:, j] = chosen
                q = euler2quat(0, np.pi / 2, 0)
                for j, zone in enumerate(self.zones):
                    xyz = torch.zeros(b, 3)
                    xyz[:, :2] = placed[:, j]
                    xyz[:, 2] = 1e-3
                    zone.set_pose(Pose.create_from_pq(p=xyz, q=q))

        @property
        def _default_sensor_configs(self):  # the policy camera: the disc area from the side, above
            return [_camera_config("pixels")]

        @property
        def _default_human_render_camera_configs(self):
            from mani_skill.sensors.camera import CameraConfig
            from mani_skill.utils import sapien_utils

            pose = sapien_utils.look_at([0.3, 0.22, 0.5], [-0.02, 0.0, 0.0])  # the table from above, opposite the arm
            return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=0.9, near=0.01, far=10)

        def zone_positions(self) -> torch.Tensor:
            return torch.stack([z.pose.p[..., :2] for z in self.zones], 1)  # [N, 4, 2]

        def evaluate(self):
            zp = self.zone_positions()
            d = (self.obj.pose.p[:, None, :2] - zp).norm(dim=-1)
            on_table = self.obj.pose.p[..., 2] < ON_TABLE_Z
            return {"in_zone": (d < self.zone_radius) & on_table[:, None], "zone_dist": d}

        def _get_obs_extra(self, info: dict):
            obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
            if self.obs_mode_struct.use_state:
                obs.update(obj_pose=self.obj.pose.raw_pose, zone_pos=self.zone_positions().flatten(1))
            return obs

        def compute_dense_reward(self, obs, action, info):
            return torch.zeros(self.num_envs, device=self.device)

        def compute_normalized_dense_reward(self, obs, action, info):
            return self.compute_dense_reward(obs, action, info)

    @register_env(ENV_ID_TWO_CAMERAS, max_episode_steps=100)
    class PushCubeToZonesTwoCamerasEnv(PushCubeToZonesEnv):
        """PushCubeToZones with a second sensor camera, :data:`CORNER_CAMERA` (``"corner_camera"``)."""

        @property
        def _default_sensor_configs(self):
            return [*super()._default_sensor_configs, _camera_config("pixels_corner")]

    _REGISTERED = True


def _camera_config(key: str):
    """The ManiSkill sensor of observation ``key`` (:data:`CAMERAS`): 64 x 64 until the env's
    ``sensor_configs`` resize it, field of view :data:`POLICY_FOV`."""
    from mani_skill.sensors.camera import CameraConfig
    from mani_skill.utils import sapien_utils

    return CameraConfig(_SENSORS[key], pose=sapien_utils.look_at(*CAMERAS[key]), width=64, height=64, fov=POLICY_FOV,
                        near=0.01, far=10)


def make_maniskill_env(num_envs: int = 1, *, control_mode: str = "pd_ee_delta_pos", sim_backend: str | None = None,
                       obs_mode: str = "state", max_episode_steps: int | None = None, env_id: str = ENV_ID, **kwargs):
    """The raw ManiSkill ``PushCubeToZones-v1`` env (CPU backend: ``num_envs`` must be 1); ``env_id``
    :data:`ENV_ID_TWO_CAMERAS` adds the corner camera.

    ``max_episode_steps=None`` keeps the registered limit (100); ``0`` removes it (SkillEnv)."""
    import gymnasium as gym

    register()
    if sim_backend is None:
        sim_backend = "physx_cuda" if torch.cuda.is_available() and num_envs > 1 else "physx_cpu"
    if sim_backend == "physx_cpu" and num_envs != 1:
        raise ValueError(f"the ManiSkill CPU backend runs one env per process (num_envs=1), got {num_envs}; "
                         "use physx_cuda on a GPU, or process-parallel envs (torchrl ParallelEnv)")
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps) if max_episode_steps > 0 else 10**9
    return gym.make(env_id, num_envs=num_envs, obs_mode=obs_mode, control_mode=control_mode,
                    sim_backend=sim_backend, render_mode=None, **kwargs)


# The "features" observation: what a pusher needs, in the table frame (metres, m/s).
FEATURES = ("tcp_xyz", "cube_xyz", "cube_minus_tcp", "cube_yaw_sincos4", "tcp_vel", "cube_vel_xy")
SHARED_DIM = 16  # sizes 3 + 3 + 3 + 2 + 3 + 2
CUBE_XY, CUBE_Z = slice(3, 5), 5  # where the cube's position sits in the features
ON_TABLE_Z = 0.02 + 5e-3  # cube centre height below which it counts as on the table (in_zone)
ZONE_BLOCK = 2  # per colour: zone centre minus cube centre (x, y)
SCENE_DIM = 7  # the scene (scene_of) before the disc centres: cube xyz, yaw sin/cos, cube velocity xy
# Where the gripper can still push the cube back from every side, table frame (x_min, x_max, y_min,
# y_max), metres. Measured at the pushing height with full-speed moves from the rest pose: the
# gripper gets to x = 0.144 (+x), -0.34 (-x along y ~ 0) and y = +-0.45 (at x ~ 0); the cube's
# half size is 0.02, so pushing a cube at x back towards the robot needs the gripper at x + 0.03.
WORKSPACE = (-0.30, 0.12, -0.35, 0.35)


def policy_camera_pixels(xyz: torch.Tensor, image_size: int, camera=POLICY_CAMERA) -> torch.Tensor:
    """Where points (``[*B, 3]``, table frame) appear in a camera's ``image_size`` square image:
    ``[*B, 2]``, (column, row) in pixels, 0 at the image's left and top edges (a pinhole at the
    camera's eye, looking at its target with z up, vertical field of view :data:`POLICY_FOV`; the
    camera is :data:`POLICY_CAMERA` unless another ``(eye, target)`` is given, such as
    :data:`CORNER_CAMERA`). Training labels for image-space perception (the keypoints of the pixel skills)."""
    eye, target = (torch.tensor(v, dtype=xyz.dtype, device=xyz.device) for v in camera)
    forward = (target - eye) / (target - eye).norm()
    left = torch.linalg.cross(torch.tensor([0.0, 0.0, 1.0], dtype=xyz.dtype, device=xyz.device), forward)
    left = left / left.norm()
    up = torch.linalg.cross(forward, left)
    rel = xyz - eye
    depth = rel @ forward
    focal = (image_size / 2) / math.tan(POLICY_FOV / 2)
    return torch.stack([image_size / 2 - focal * (rel @ left) / depth, image_size / 2 - focal * (rel @ up) / depth], -1)


def features_of(tcp: torch.Tensor, tcp_vel: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
    """The ``"features"`` observation (:data:`FEATURES`, then per colour the disc centre minus the
    cube's, x y) from the gripper's position and velocity (``[*B, 3]`` each, its proprioception) and
    the scene (``[*B, 7 + 2 k]``, :func:`scene_of`'s layout). The one writer of the layout: the env
    and the scene-estimating pixel skills both build their features here."""
    cube, yaw, cube_vel = scene[..., 0:3], scene[..., 3:5], scene[..., 5:7]
    zones = scene[..., SCENE_DIM:].unflatten(-1, (-1, 2)) - cube[..., None, :2]
    return torch.cat([tcp, cube, cube - tcp, yaw, tcp_vel, cube_vel, zones.flatten(-2)], -1)


def scene_of(features: torch.Tensor) -> torch.Tensor:
    """What a camera has to recover of the features (the rest is proprioception): ``[*B, 7 + 2 k]``,
    the cube's position (3), ``sin/cos`` of 4 x its yaw (2), its velocity in the plane (2), then each
    disc's centre (x, y, table frame). :func:`features_of` inverts it."""
    cube = features[..., 3:6]
    zones = features[..., SHARED_DIM:].unflatten(-1, (-1, 2)) + cube[..., None, :2]
    return torch.cat([cube, features[..., 9:11], features[..., 14:16], zones.flatten(-2)], -1)


def scene_noise(shape, sigma: float, k: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Gaussian errors (std ``sigma`` metres) of a perception estimate of the scene (``[*shape, 7 +
    2 k]``, :func:`scene_of`'s layout): on the cube's planar position and on each disc centre, zero
    elsewhere (height, yaw and velocity)."""
    n = torch.zeros(*shape, SCENE_DIM + 2 * k)
    n[..., 0:2] = torch.randn(*shape, 2, generator=generator) * sigma
    n[..., SCENE_DIM:] = torch.randn(*shape, 2 * k, generator=generator) * sigma
    return n


def with_scene_error(features: torch.Tensor, error: torch.Tensor) -> torch.Tensor:
    """The ``"features"`` observation as an estimate that is off by ``error`` (``[*B, 7 + 2 k]``, see
    :func:`scene_noise`) would see it: the cube's and the discs' blocks moved consistently, the
    proprioception kept."""
    return features_of(features[..., 0:3], features[..., 11:14], scene_of(features) + error.to(features.dtype))


def detour_on(obs: torch.Tensor, cube: torch.Tensor, centres: torch.Tensor, goal: torch.Tensor, avoid: torch.Tensor,
              *, goal_select, clearance: float, pass_radius: float) -> torch.Tensor:
    """The features ``obs [B, D]`` with the goal colour's block pointing at
    :func:`~torchrl_stl.envs.zone_task.detour_target` from the cube ``[B, 2]`` around the avoided
    disc centres (``centres [B, k, 2]``); ``obs`` itself where nothing is avoided."""
    if goal_select is None or not bool((avoid > 0.5).any()):
        return obs
    off, _, size = goal_select
    target = (centres * goal[..., None]).sum(-2)
    aim = detour_target(cube, target, centres, avoid, clearance=clearance, pass_radius=pass_radius)
    return with_goal_block(obs, goal.argmax(-1), aim - cube, offset=off, size=size)


def detour_features(tensordict: TensorDictBase, goal: torch.Tensor, avoid: torch.Tensor, *, goal_select,
                    clearance: float, pass_radius: float) -> torch.Tensor:
    """:meth:`ManiSkillZonesEnv.detour_observation` on any tensordict with the env's keys
    (``observation``, ``cube_pos``, ``zone_pos``): :func:`detour_on` with the true positions. A
    teacher can label recorded frames with it, away from the simulator."""
    return detour_on(tensordict["observation"], tensordict["cube_pos"], tensordict["zone_pos"][..., 0, :], goal,
                     avoid, goal_select=goal_select, clearance=clearance, pass_radius=pass_radius)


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
        raw_obs, _ = self._env.reset(seed=seed)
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
        from .contract import get_env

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
