"""The ManiSkill3 task ``PushCubeToZones-v1`` itself: the scene (a Panda arm, a cube, four
coloured discs at random separated places), its cameras, and its registration with ManiSkill.
Importing this module does not import ManiSkill; :func:`register` and :func:`make_maniskill_env` do."""

from __future__ import annotations

import os

import torch

from ..zone_task import first_clear

__all__ = ["ZONE_COLORS", "ZONE_RADIUS", "ENV_ID", "ENV_ID_TWO_CAMERAS", "POLICY_CAMERA", "POLICY_FOV",
           "CORNER_CAMERA", "CAMERAS", "CUBE_RGBA", "TCP_START_XY", "ON_TABLE_Z", "register", "make_maniskill_env"]

ZONE_COLORS = ("red", "green", "yellow", "blue")
# The policy camera (eye, target), table frame: beside the table (+y), 65 cm up. Chosen by measured
# visibility over pushes (docs/RESULTS.md, "ManiSkill from pixels"): the arm hides the cube in 8% of the
# frames from here, against 20% from the earlier view over the far corner.
POLICY_CAMERA = ([-0.06, 0.5, 0.65], [-0.06, 0.0, 0.0])
POLICY_FOV = 0.9  # its vertical field of view, radians
# The second camera of ``second_camera=True`` (same field of view): over the far corner, opposite the arm.
# Over chained pushes the policy camera misses the cube in 12% of the frames of a push, the two together
# in 0.1% (experiments/probes/pixel_second_camera.py).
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
ON_TABLE_Z = 0.02 + 5e-3  # cube centre height below which it counts as on the table (in_zone)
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
