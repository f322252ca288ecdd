"""What the ManiSkill push task's observations hold and where things are: the "features" layout
(gripper, cube, disc centres relative to the cube), the scene estimate of pixel skills, the
workspace box, the policy camera's projection, and the detour around avoided discs."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from ...networks import with_goal_block
from ..zone_task import detour_target
from .task import ON_TABLE_Z, POLICY_CAMERA, POLICY_FOV

__all__ = ["FEATURES", "SHARED_DIM", "CUBE_XY", "CUBE_Z", "ON_TABLE_Z", "ZONE_BLOCK", "SCENE_DIM", "WORKSPACE",
           "policy_camera_pixels", "features_of", "scene_of", "scene_noise", "with_scene_error", "detour_on",
           "detour_features"]

# The "features" observation: what a pusher needs, in the table frame (metres, m/s).
FEATURES = ("tcp_xyz", "cube_xyz", "cube_minus_tcp", "cube_yaw_sincos4", "tcp_vel", "cube_vel_xy")
SHARED_DIM = 16  # sizes 3 + 3 + 3 + 2 + 3 + 2
CUBE_XY, CUBE_Z = slice(3, 5), 5  # where the cube's position sits in the features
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
