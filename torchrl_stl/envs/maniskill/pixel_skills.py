"""Pixel-based skills: the push skills and their values from the policy camera.

A :class:`PixelSkillLibrary` has the interface of :class:`~torchrl_stl.modules.SkillLibrary`
(``act``, ``values``, ``names``, ``k``, ``save`` / ``load``) but its networks read only
:attr:`~PixelSkillLibrary.obs_keys` of the env's tensordict: the camera image (``"pixels"``, uint8
``[*B, H, W, 3]``) and the gripper's proprioception (``"proprio"``, ``[*B, 6]``), plus the goal
one-hot and the avoid multi-hot for the actor. Nothing privileged (no cube or disc positions).
SkillEnv and VFSTransform hand such a library ``tensordict.select(*obs_keys)`` as its
observation. It is trained by distillation from a state-based teacher
(:mod:`torchrl_stl.recipes.distill_pixels`).

Two heads on the image encoder:

* **direct** (``teacher=None``): an actor and a value MLP read the image features and the
  proprioception and learn the teacher's actions and values outright;
* **scene** (``teacher=`` a state-based :class:`~torchrl_stl.modules.SkillLibrary`): an MLP
  estimates the scene the camera shows (the cube's position, yaw and velocity and the discs' centres,
  :func:`~torchrl_stl.envs.maniskill.scene_of`'s layout); with the gripper's proprioception that
  makes the teacher's features, and the teacher's own (frozen) networks act and value on them, the
  detour around avoided discs included. Perception is then a regression with a dense target, which
  needs far fewer frames than learning the actions through the image.

With ``second_camera=True`` the keypoint scene head also reads ``"pixels_corner"`` (the env's
second camera, over the far corner): where the gripper hides the cube from one camera the other
mostly sees it.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from torch import nn
from torchrl.modules import MLP, ConvNet

from ...modules.skills import SkillCheckpointError, SkillLibrary, read_library, write_library
from .layout import ON_TABLE_Z, SCENE_DIM, WORKSPACE, detour_on, features_of
from .task import ZONE_RADIUS

__all__ = ["PixelSkillLibrary", "PixelEncoder", "KeypointEncoder", "PIXEL_KIND", "PRIVILEGED_KEYS", "ENCODERS"]

PIXEL_KIND = "torchrl_stl.PixelSkillLibrary"
ENCODERS = ("conv", "keypoints")
PRIVILEGED_KEYS = ("observation", "cube_pos", "zone_pos", "tcp_pos", "inside")
"""Keys a pixel skill's networks must never read (the simulator's state and the features)."""


class PixelEncoder(nn.Module):
    """uint8 images ``[*B, H, W, 3]`` -> features ``[*B, feature]``: a TorchRL ``ConvNet`` (stride-2
    convolutions, ReLU) and a linear layer; with ``coords``, two channels holding each pixel's row
    and column in [-1, 1] are appended to the image (CoordConv), so positions are easy to read out."""

    def __init__(self, image_size: int, channels: Sequence[int] = (32, 64, 64), kernels: Sequence[int] = (5, 3, 3),
                 feature: int = 256, coords: bool = False):
        super().__init__()
        self.image_size, self.coords = int(image_size), bool(coords)
        self.conv = ConvNet(in_features=5 if self.coords else 3, num_cells=list(channels), kernel_sizes=list(kernels),
                            strides=[2] * len(channels), activation_class=nn.ReLU)
        if self.coords:
            line = torch.linspace(-1.0, 1.0, self.image_size)
            self.register_buffer("grid", torch.stack(torch.meshgrid(line, line, indexing="ij")), persistent=False)
        with torch.no_grad():
            n = self.conv(torch.zeros(1, 5 if self.coords else 3, self.image_size, self.image_size)).shape[-1]
        self.out = nn.Sequential(nn.Linear(n, feature), nn.ReLU())

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        lead = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:]).permute(0, 3, 1, 2).to(torch.float32) / 255.0
        if self.coords:
            x = torch.cat([x, self.grid.expand(x.shape[0], -1, -1, -1)], 1)
        return self.out(self.conv(x)).reshape(*lead, -1)


class KeypointEncoder(nn.Module):
    """uint8 images ``[*B, H, W, 3]`` -> ``points`` keypoints ``[*B, points, 3]``: each is the
    expected image position (x, y in [-1, 1]) of a learned heat map under its spatial softmax, and
    the map's peak probability (how sure it is). Convolutions of stride 2, 2, 1 (``channels``) and a
    1 x 1 convolution to the maps; no fully connected layer, so where a thing is in the image stays
    where it is in the features (the encoder cannot memorise layouts the way a flattening layer can)."""

    def __init__(self, image_size: int, points: int, channels: Sequence[int] = (16, 32, 32)):
        super().__init__()
        if len(channels) != 3:
            raise ValueError(f"a keypoint encoder has 3 convolutions, got channels {tuple(channels)}")
        self.image_size, self.points = int(image_size), int(points)
        c1, c2, c3 = (int(c) for c in channels)
        self.conv = nn.Sequential(nn.Conv2d(3, c1, 5, stride=2, padding=2), nn.ReLU(),
                                  nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.ReLU(),
                                  nn.Conv2d(c2, c3, 3, stride=1, padding=1), nn.ReLU(),
                                  nn.Conv2d(c3, self.points, 1))
        self.log_temperature = nn.Parameter(torch.zeros(()))
        with torch.no_grad():
            h, w = self.conv(torch.zeros(1, 3, self.image_size, self.image_size)).shape[-2:]
        self.register_buffer("xs", torch.linspace(-1.0, 1.0, w).repeat(h), persistent=False)
        self.register_buffer("ys", torch.linspace(-1.0, 1.0, h).repeat_interleave(w), persistent=False)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.with_maps(pixels)[0]

    def with_maps(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(keypoints [*B, points, 3], log-probabilities of the maps [*B, points, h, w])``."""
        lead = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:]).permute(0, 3, 1, 2).to(torch.float32) / 255.0
        maps = self.conv(x)
        h, w = maps.shape[-2:]
        logp = (maps.flatten(2) / self.log_temperature.exp()).log_softmax(-1)   # [N, points, h * w]
        prob = logp.exp()
        out = torch.stack([prob @ self.xs, prob @ self.ys, prob.amax(-1)], -1)  # [N, points, 3]
        return out.reshape(*lead, self.points, 3), logp.reshape(*lead, self.points, h, w)

    @property
    def stride(self) -> int:
        """Image pixels per map cell (map cell ``(i, j)`` is centred on pixel ``(stride i, stride j)``)."""
        return 4


class PixelSkillLibrary(nn.Module):
    """``k`` pixel-based goal-reaching (and avoiding) skills with their values.

    Direct head (``teacher=None``): the actor reads ``[encoder(pixels), proprio, goal one-hot, avoid
    multi-hot]`` and returns the action (``tanh``, deterministic); the critic reads
    ``[encoder(pixels), proprio]`` and returns the ``k`` reach values at once (the VFS, clamped to
    [0, 1]). Actor and critic share the image encoder.

    Scene head (``teacher`` given): ``scene_head([encoder(pixels), proprio])`` estimates the scene
    (:meth:`scene`); :meth:`features` completes it with the proprioception into the teacher's
    features; actions are the teacher's on them (detoured around the avoid set's estimated discs) and
    the values the teacher's, 1 where the estimated cube lies in the estimated disc.

    Args:
        names: the skills (goal colours), in the VFS order.

    Keyword Args:
        image_size: side of the square camera image.
        proprio_dim: size of the ``"proprio"`` vector.
        action_dim: size of the action.
        channels, kernels: the convolutions (stride 2 each).
        feature: size of the image features.
        hidden: hidden sizes of the actor and value heads.
        avoid_conditioned: the actor takes an avoid set.
        coords: CoordConv inputs (:class:`PixelEncoder`).
        teacher: a state-based reach-avoid :class:`~torchrl_stl.modules.SkillLibrary` with
            goal-position blocks (or its :meth:`~torchrl_stl.modules.SkillLibrary.config`): the scene
            head. Its weights are frozen and saved with the library.
        scene: the scene head's constants: ``zone_radius``, ``on_table_z`` (the values' inside
            test), ``clearance`` and ``pass_radius`` (the detour), ``backoff`` (metres the gripper
            backs away from the cube while an option holds at its goal, :meth:`hold_action`; 0: it
            stays where it is), ``yaw_samples`` (n > 0: act on the teacher's action averaged over n
            cube yaws instead of the estimated yaw; 0: the estimate's), ``hold_latch`` (true: an
            option that has seen its goal reached holds until it ends, :attr:`hold_latch`),
            ``edge_margin`` (metres: no push of the cube towards a box edge it is that close to,
            :meth:`guard_edges`; 0: none).
        encoder: ``"conv"`` (:class:`PixelEncoder`) or ``"keypoints"`` (:class:`KeypointEncoder`, with
            the scene head only: a keypoint for the cube, then one per disc, mapped to the table by
            an MLP they share; ``channels`` are its 3 convolutions).
        second_camera: the keypoint scene head also reads ``"pixels_corner"``, the image of
            :data:`~torchrl_stl.envs.maniskill.CORNER_CAMERA` (``ManiSkillZonesEnv(second_camera=True)``):
            a second keypoint encoder, whose keypoints the scene MLP reads beside the first's and the
            proprioception, and which then corrects the discs' positions as well as the cube's.
        members: configs of other scene-head pixel skills (:meth:`config`) whose estimates join this
            library's own: the scene it acts on is the coordinate-wise median of all of them (the mean
            of two), :meth:`with_members`. Their weights are saved with the library; only their
            estimates are used (the teacher, the scene constants and the hold stay this library's).
        meta: free-form metadata (``env_name``, ``env``: the low-level env's config, ...).
    """

    obs_keys = ("pixels", "proprio")
    inside_threshold = None

    def __init__(self, names: Sequence[str], *, image_size: int = 64, proprio_dim: int = 6, action_dim: int = 2,
                 channels: Sequence[int] = (32, 64, 64), kernels: Sequence[int] = (5, 3, 3), feature: int = 256,
                 hidden: Sequence[int] = (256, 256), avoid_conditioned: bool = True, coords: bool = False,
                 teacher: SkillLibrary | Mapping | None = None, scene: Mapping | None = None,
                 encoder: str = "conv", second_camera: bool = False, members: Sequence[Mapping] | None = None,
                 meta: Mapping | None = None):
        super().__init__()
        self.names = tuple(names)
        self.k, self.image_size = len(self.names), int(image_size)
        self.proprio_dim, self.action_dim = int(proprio_dim), int(action_dim)
        self.channels, self.kernels, self.feature = tuple(channels), tuple(kernels), int(feature)
        self.hidden, self.avoid_conditioned = tuple(hidden), bool(avoid_conditioned)
        self.meta, self.coords = dict(meta or {}), bool(coords)
        if encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {', '.join(ENCODERS)}, got {encoder!r}")
        if encoder == "keypoints" and teacher is None:
            raise ValueError("the keypoint encoder feeds the scene head: give a teacher")
        self.encoder_kind, self.second_camera = encoder, bool(second_camera)
        if self.second_camera and encoder != "keypoints":
            raise ValueError("a second camera feeds the keypoint scene head: set encoder='keypoints'")
        if self.second_camera:  # the instance's keys: the corner image too
            self.obs_keys = ("pixels", "pixels_corner", "proprio")
        if encoder == "conv":
            self.encoder = PixelEncoder(self.image_size, self.channels, self.kernels, self.feature, self.coords)
        else:  # a keypoint for the cube, then one per disc
            self.encoder = KeypointEncoder(self.image_size, 1 + self.k, self.channels)
            if self.second_camera:
                self.encoder_corner = KeypointEncoder(self.image_size, 1 + self.k, self.channels)
        self.teacher = None if teacher is None else self._frozen_teacher(teacher)
        if self.teacher is None:
            extra = self.k * (2 if self.avoid_conditioned else 1)
            self.actor_head = MLP(in_features=self.feature + self.proprio_dim + extra, out_features=self.action_dim,
                                  num_cells=list(self.hidden), activation_class=nn.ReLU)
            self.value_head = MLP(in_features=self.feature + self.proprio_dim, out_features=self.k,
                                  num_cells=list(self.hidden), activation_class=nn.ReLU)
            self.scene_constants = None
        else:
            self.scene_constants = {"zone_radius": ZONE_RADIUS, "on_table_z": ON_TABLE_Z, "clearance": 0.0,
                                    "pass_radius": 0.0, "backoff": 0.0, "yaw_samples": 0, **dict(scene or {})}
            if encoder == "conv":
                self.scene_head = MLP(in_features=self.feature + self.proprio_dim, out_features=SCENE_DIM + 2 * self.k,
                                      num_cells=list(self.hidden), activation_class=nn.ReLU)
            else:  # image position (and which keypoint) -> table position, shared by the keypoints; the rest
                points = 1 + self.k
                self.to_table = MLP(in_features=2 + points, out_features=2, num_cells=[64, 64], activation_class=nn.ReLU)
                views = 2 if self.second_camera else 1  # with two, it corrects the discs too
                self.scene_head = MLP(in_features=3 * points * views + self.proprio_dim,
                                      out_features=SCENE_DIM + (2 * self.k if self.second_camera else 0),
                                      num_cells=list(self.hidden), activation_class=nn.ReLU)
        self.members = nn.ModuleList()
        self._add_members(members or ())
        self.manifest: dict = {}

    def _add_members(self, members) -> None:
        """Appends ensemble members (configs or libraries, :meth:`_member`); the instance's keys then
        include every member's images."""
        self.members.extend(self._member(m) for m in members)
        self.obs_keys = tuple(dict.fromkeys([*self.obs_keys, *(k for m in self.members for k in m.obs_keys)]))

    def _member(self, config: Mapping) -> "PixelSkillLibrary":
        """A member of the scene ensemble, built from its config and checked to estimate the same scene."""
        if self.teacher is None:
            raise ValueError("an ensemble of scene estimates needs a scene head (build the library with a teacher)")
        member = config if isinstance(config, PixelSkillLibrary) else PixelSkillLibrary(**dict(config))
        if member.teacher is None or tuple(member.names) != self.names or member.proprio_dim != self.proprio_dim:
            raise ValueError(f"an ensemble member must be scene-head pixel skills of {self.names} "
                             f"(got {member.names}, {'a scene head' if member.teacher is not None else 'no scene head'})")
        if member.image_size != self.image_size:
            raise ValueError(f"an ensemble member sees {member.image_size} x {member.image_size} images, "
                             f"these skills {self.image_size} x {self.image_size}")
        if len(member.members):
            raise ValueError("an ensemble member has members of its own: list them all in one ensemble")
        member.requires_grad_(False)
        return member

    def with_members(self, *others: "PixelSkillLibrary") -> "PixelSkillLibrary":
        """A copy that acts on the coordinate-wise median of its own scene estimate and ``others'``
        (the mean of two): independently distilled estimators err in different frames, and the median
        of three ignores one that is far off. The teacher, the scene constants and the hold are this
        library's; the env must render every member's cameras (``meta["env"]`` says so).

        Raises:
            ValueError: no scene head here or in a member, other goals, or a member that is an
                ensemble itself.
        """
        new = copy.deepcopy(self)
        new._add_members(copy.deepcopy(o) for o in others)
        if "pixels_corner" in new.obs_keys:
            new.meta["env"] = {**new.meta.get("env", {}), "second_camera": True}
        return new

    def _frozen_teacher(self, teacher) -> SkillLibrary:
        if isinstance(teacher, Mapping):
            teacher = SkillLibrary.from_config(teacher)
        if not isinstance(teacher, SkillLibrary) or teacher.goal_select is None:
            raise ValueError("the scene head needs a state-based SkillLibrary with goal-position blocks (goal_select)")
        if tuple(teacher.names) != self.names or teacher.action_dim != self.action_dim:
            raise ValueError(f"teacher skills {teacher.names} (action size {teacher.action_dim}) do not match "
                             f"{self.names} (action size {self.action_dim})")
        if self.proprio_dim != 6:
            raise ValueError("the scene head reads proprio = gripper position (3) and velocity (3)")
        teacher = copy.deepcopy(teacher)
        teacher.requires_grad_(False)
        return teacher

    def with_teacher(self, teacher: SkillLibrary) -> "PixelSkillLibrary":
        """A copy whose scene head acts through ``teacher`` (a state-based library of the same
        architecture as the current one, e.g. one fine-tuned to push from noisy estimates); the
        image encoder and the scene estimate are kept.

        Raises:
            ValueError: no scene head, or a teacher of another architecture.
        """
        if self.teacher is None:
            raise ValueError("these pixel skills have no scene head (built without a teacher)")
        if teacher.config() != self.teacher.config():
            raise ValueError("the new teacher's architecture differs from the one these pixel skills were built with")
        new = copy.deepcopy(self)
        new.teacher.load_state_dict(teacher.state_dict())
        return new

    # ----- what the networks read -----------------------------------------------------------------
    @property
    def in_keys(self) -> list[str]:
        """Every tensordict key the networks read (the actor's; the critic reads the first two)."""
        return [*self.obs_keys, "goal", *(["avoid"] if self.avoid_conditioned else [])]

    def _parts(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        pixels, proprio = self._inputs(obs)
        return self.encoder(pixels), proprio

    def _inputs(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        return self._image(obs, "pixels"), self._read(obs, "proprio").to(torch.float32)

    def _read(self, obs, key: str) -> torch.Tensor:
        try:
            return obs[key]
        except (KeyError, TypeError, IndexError):
            raise ValueError(f"pixel skills read a tensordict with {', '.join(self.obs_keys)}") from None

    def _image(self, obs, key: str) -> torch.Tensor:
        pixels = self._read(obs, key)
        if tuple(pixels.shape[-3:]) != (self.image_size, self.image_size, 3):
            raise ValueError(f"{key} of shape {tuple(pixels.shape[-3:])}; these skills see "
                             f"{self.image_size} x {self.image_size} RGB images")
        return pixels

    def _estimate(self, obs, maps: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(scene estimate, proprio)`` (the scene head); the keypoint encoder's log-probability maps
        go to ``maps["maps"]`` where ``maps`` is given. With :attr:`members`, the estimate is the
        coordinate-wise median of this library's and theirs (the maps stay this library's)."""
        scene, proprio = self._own_estimate(obs, maps)
        if not len(self.members):
            return scene, proprio
        every = torch.stack([scene, *(m._own_estimate(obs)[0] for m in self.members)]).sort(0).values
        n = every.shape[0]
        return (every[(n - 1) // 2] + every[n // 2]) / 2, proprio

    def _own_estimate(self, obs, maps: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        pixels, proprio = self._inputs(obs)
        if self.encoder_kind == "conv":
            return self.scene_head(torch.cat([self.encoder(pixels), proprio], -1)), proprio
        points, logp = self.encoder.with_maps(pixels)                         # [*B, 1 + k, 3]
        if maps is not None:
            maps["maps"] = logp
        which = torch.eye(points.shape[-2], device=points.device).expand(*points.shape[:-1], -1)
        xy = self.to_table(torch.cat([points[..., :2], which], -1))            # [*B, 1 + k, 2]
        # a correction of the cube's position (where the gripper hides it, the keypoint is lost: the
        # gripper's position and the keypoints' confidences tell where it is), then its height, yaw, velocity
        seen = [points.flatten(-2)]
        if self.second_camera:  # the corner view's keypoints too; the head then corrects the discs as well
            corner, logp_corner = self.encoder_corner.with_maps(self._image(obs, "pixels_corner"))
            if maps is not None:
                maps["maps_corner"] = logp_corner
            seen.append(corner.flatten(-2))
        rest = self.scene_head(torch.cat([*seen, proprio], -1))
        discs = xy[..., 1:, :].flatten(-2)
        if self.second_camera:
            discs = discs + rest[..., SCENE_DIM:]
        return torch.cat([xy[..., 0, :] + rest[..., :2], rest[..., 2:SCENE_DIM], discs], -1), proprio

    def forward_all(self, obs, goal: torch.Tensor, avoid: torch.Tensor | None = None):
        """``(action before tanh [*B, action_dim], values before clamping [*B, k])`` with one
        encoder pass (training)."""
        out = self.outputs(obs, goal, avoid)
        return out["action"], out["values"]

    def outputs(self, obs, goal: torch.Tensor, avoid: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One encoder pass: ``action`` (before tanh), ``values`` (before clamping) and, with the
        scene head, ``scene`` (the estimate, :meth:`scene`); with the keypoint encoder ``maps``, the
        log-probability heat maps (``[*B, 1 + k, h, w]``: the cube's, then each disc's; with a second
        camera ``maps_corner``, its own)."""
        if self.teacher is None:
            feat, proprio = self._parts(obs)
            return {"action": self._actor(feat, proprio, goal, avoid),
                    "values": self.value_head(torch.cat([feat, proprio], -1))}
        extra: dict = {}
        scene, proprio = self._estimate(obs, extra)
        return {"scene": scene, **extra, **self.from_scene(scene, proprio, goal, avoid)}

    def from_scene(self, scene: torch.Tensor, proprio: torch.Tensor, goal: torch.Tensor,
                   avoid: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """What the scene head makes of a scene (``[*B, 7 + 2 k]``) and the proprioception
        (``[*B, 6]``): ``action`` (before tanh: the teacher's, detoured around the avoided discs) and
        ``values`` (the teacher's reach values, 1 where the cube lies in the disc; unclamped)."""
        if self.teacher is None:
            raise ValueError("these pixel skills have no scene head (built without a teacher)")
        proprio = proprio.to(torch.float32)
        features = features_of(proprio[..., :3], proprio[..., 3:6], scene)
        return {"action": self._yaw_free_actor(scene, proprio, goal, avoid) if self._yaw_samples
                else self._scene_actor(scene, features, goal, avoid),
                "values": self._scene_values(scene, features)}

    @property
    def _yaw_samples(self) -> int:  # the scene head only (from_scene), which always has its constants
        return int(self.scene_constants.get("yaw_samples", 0))

    def _yaw_free_actor(self, scene, proprio, goal, avoid):
        """The scene constant ``yaw_samples`` = n > 0: the teacher's action averaged over n cube yaws
        spread evenly over the cube's quarter turn, in place of the estimated yaw (a single frame
        barely shows it); returned before tanh, as the other head's."""
        turns = torch.arange(self._yaw_samples, dtype=scene.dtype, device=scene.device) * (2 * torch.pi / self._yaw_samples)
        actions = []
        for turn in turns:  # 4 x yaw over a full circle
            s = scene.clone()
            s[..., 3], s[..., 4] = torch.sin(turn), torch.cos(turn)
            f = features_of(proprio[..., :3], proprio[..., 3:6], s)
            actions.append(torch.tanh(self._scene_actor(s, f, goal, avoid)))
        return torch.atanh(torch.stack(actions).mean(0).clamp(-0.999999, 0.999999))

    def scene(self, obs) -> torch.Tensor:
        """The scene head's estimate ``[*B, 7 + 2 k]`` (cube xyz, sin/cos of 4 x yaw, cube velocity
        xy, each disc's centre xy; metres, table frame)."""
        if self.teacher is None:
            raise ValueError("these pixel skills have no scene head (built without a teacher)")
        return self._estimate(obs)[0]

    def features(self, obs) -> torch.Tensor:
        """The teacher's features, from the estimated scene and the proprioception: ``[*B, obs_dim]``."""
        scene = self.scene(obs)
        proprio = obs["proprio"].to(torch.float32)
        return features_of(proprio[..., :3], proprio[..., 3:6], scene)

    def _scene_actor(self, scene, features, goal, avoid):
        lead, goal = features.shape[:-1], goal.to(features.dtype).expand(*features.shape[:-1], self.k)
        flat, g = features.reshape(-1, features.shape[-1]), goal.reshape(-1, self.k)
        a = None if avoid is None or not self.avoid_conditioned else avoid.to(features.dtype).expand_as(goal)
        if a is not None:
            a = a.reshape(-1, self.k)
            s = scene.reshape(-1, scene.shape[-1])
            flat = detour_on(flat, s[:, :2], s[:, SCENE_DIM:].unflatten(-1, (self.k, 2)), g, a,
                             goal_select=self.teacher.goal_select, clearance=self.scene_constants["clearance"],
                             pass_radius=self.scene_constants["pass_radius"])
        loc, _ = self.teacher.actor_net(flat, g, a)
        return loc.reshape(*lead, -1)

    def _scene_values(self, scene, features):
        v = self.teacher.values(features, clamp=False)
        return torch.where(self._seen_inside(scene), torch.ones_like(v), v)

    hold_margin: float = 0.015
    """Metres inside the estimated disc edge where :meth:`sees_goal` holds: the scene estimate errs
    by about a centimetre (cube 0.5 cm, discs 0.8 cm, medians of the shipped run), so a hold at the
    estimated edge would stop pushes short of the real disc. The values keep the disc's own radius."""

    @property
    def hold_latch(self) -> bool:
        """The scene constant ``hold_latch`` (default false): ``SkillEnv``'s hold latches, so an option
        that has seen its goal reached (:meth:`sees_goal`) holds until it ends. The estimate flickers
        at the disc's edge; without the latch a frame that no longer sees the cube inside hands it
        back to the teacher, which pushes a cube it sees in the wrong place."""
        return bool(self.scene_constants.get("hold_latch", False)) if self.scene_constants else False

    def _seen_inside(self, scene: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
        """``[*B, k]`` bool: the estimated cube lies in each estimated disc (``margin`` metres
        inside its edge), on the table."""
        zones = scene[..., SCENE_DIM:].unflatten(-1, (self.k, 2))
        return ((zones - scene[..., None, :2]).norm(dim=-1) < self.scene_constants["zone_radius"] - margin) \
            & (scene[..., 2:3] < self.scene_constants["on_table_z"])

    def sees_goal(self, obs, goal: torch.Tensor) -> torch.Tensor:
        """``[*B]`` bool: the goal (one-hot ``[*B, k]``) is reached as these skills see it: the scene
        head's cube :attr:`hold_margin` inside its goal disc (the direct head: the goal's value at
        0.99 or more). What ``SkillEnv``'s hold decides from, in place of the env's flags."""
        goal = goal.to(torch.float32) > 0.5
        if self.teacher is not None:
            return (self._seen_inside(self.scene(obs), self.hold_margin) & goal).any(-1)
        return ((self.values(obs) >= 0.99) & goal).any(-1)

    @property
    def move_per_action(self) -> float:
        """Metres the gripper moves per unit of action and low-level step: the env's ``action_scale``
        (``meta["env"]``, default 0.5) of the controller's 10 cm; :meth:`hold_action` slows by it."""
        return 0.1 * float(self.meta.get("env", {}).get("action_scale", 0.5))

    def hold_action(self, obs) -> torch.Tensor | None:
        """The action while an option holds at its goal (SkillEnv ``on_reach="hold"``), or ``None``
        for the env's brake. With the scene constant ``backoff`` > 0, the gripper backs away from the
        estimated cube, straight out from it in the plane, until it is ``backoff`` metres from its
        centre, and then stays: the pushing gripper ends beside the cube, where it hides it from the
        camera, and the next option's push starts from a clear view of it."""
        backoff = 0.0 if self.scene_constants is None else float(self.scene_constants.get("backoff", 0.0))
        if backoff <= 0.0:
            return None
        scene, proprio = self._estimate(obs)
        away = proprio[..., :2] - scene[..., :2]
        dist = away.norm(dim=-1, keepdim=True)
        speed = ((backoff - dist) / self.move_per_action).clamp(0.0, 1.0)
        return away / dist.clamp_min(1e-6) * speed

    def _actor(self, feat, proprio, goal, avoid):
        parts = [feat, proprio, goal.to(feat.dtype)]
        if self.avoid_conditioned:
            none = torch.zeros_like(goal, dtype=feat.dtype)
            parts.append(none if avoid is None else avoid.to(feat.dtype).expand_as(goal))
        return self.actor_head(torch.cat(parts, -1))

    # ----- the SkillLibrary interface ---------------------------------------------------------------
    def one_hot(self, skill: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.one_hot(skill.long(), self.k).float()

    def act(self, obs, skill: torch.Tensor, avoid: torch.Tensor | None = None, *,
            deterministic: bool = True) -> torch.Tensor:
        """Action of skill ``skill`` (``[*B]`` indices or ``[*B, k]`` one-hot) on ``obs`` (a tensordict
        or dict with :attr:`obs_keys`), optionally avoiding ``avoid``: ``[*B, action_dim]``."""
        if not deterministic:
            raise ValueError("pixel skills are deterministic (distilled); use deterministic=True")
        goal = skill if skill.shape[-1:] == (self.k,) and skill.dtype.is_floating_point else self.one_hot(skill)
        if avoid is not None and not self.avoid_conditioned and bool((avoid > 0.5).any()):
            raise ValueError("these pixel skills are not avoid-conditioned")
        if self.teacher is not None:
            out = self.outputs(obs, goal, avoid if self.avoid_conditioned else None)
            return self.guard_edges(torch.tanh(out["action"]), out["scene"], obs["proprio"].to(torch.float32))
        feat, proprio = self._parts(obs)
        return torch.tanh(self._actor(feat, proprio, goal, avoid if self.avoid_conditioned else None))

    EDGE_REACH = 0.07
    """Metres between the gripper and the estimated cube within which :meth:`guard_edges` counts the
    gripper as pushing it (a push holds the gripper about 4.5 cm from the cube's centre)."""

    def guard_edges(self, action: torch.Tensor, scene: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """The scene constant ``edge_margin`` = m > 0: where the estimated cube is within m metres of an
        edge of the reachable box (``meta["workspace"]``, else :data:`~torchrl_stl.envs.maniskill.WORKSPACE`)
        and the gripper is beside it on the inner side (within :attr:`EDGE_REACH`), the action loses its
        component towards that edge, so the gripper cannot push the cube out of the box, from which
        no push brings it back. Every other action, and a gripper on the outer side (getting behind
        the cube to push it back in), is left as it is. ``m`` = 0 (default): the action unchanged."""
        margin = 0.0 if self.scene_constants is None else float(self.scene_constants.get("edge_margin", 0.0))
        if margin <= 0.0:
            return action
        x0, x1, y0, y1 = (float(v) for v in self.meta.get("workspace", WORKSPACE))
        cube, grip = scene[..., :2].to(action.dtype), proprio[..., :2].to(action.dtype)
        normals = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]], dtype=action.dtype,
                               device=action.device)  # outward, for the edges x0, x1, y0, y1
        room = torch.stack([cube[..., 0] - x0, x1 - cube[..., 0], cube[..., 1] - y0, y1 - cube[..., 1]], -1)
        gap = cube - grip
        ahead = (gap[..., None, :] * normals).sum(-1) > 0  # the cube lies further out than the gripper
        near = gap.norm(dim=-1, keepdim=True) < self.EDGE_REACH
        outward = (action[..., None, :] * normals).sum(-1)
        cut = torch.where((room < margin) & ahead & near & (outward > 0), outward, torch.zeros_like(outward))
        return action - (cut[..., None] * normals).sum(-2)

    def values(self, obs, *, clamp: bool = True) -> torch.Tensor:
        """The VFS from pixels: ``[*B, k]`` reach values (clamped to [0, 1])."""
        if self.teacher is not None:
            scene = self.scene(obs)
            proprio = obs["proprio"].to(torch.float32)
            v = self._scene_values(scene, features_of(proprio[..., :3], proprio[..., 3:6], scene))
            return v.clamp(0.0, 1.0) if clamp else v
        feat, proprio = self._parts(obs)
        v = self.value_head(torch.cat([feat, proprio], -1))
        return v.clamp(0.0, 1.0) if clamp else v

    def value(self, obs, goal: torch.Tensor, avoid: torch.Tensor | None = None) -> torch.Tensor:
        """Value of the goal one-hot ``goal``: ``[*B]`` (unclamped)."""
        return (self.values(obs, clamp=False) * goal.to(torch.float32)).sum(-1)

    def check_env(self, env) -> None:
        """Raises :class:`SkillCheckpointError` unless ``env`` observes pixels of this size and proprio."""
        spec = env.observation_spec
        problems = [f"no {key!r} in its observations" for key in self.obs_keys if key not in spec.keys()]
        for key in [k for k in self.obs_keys if k.startswith("pixels") and k in spec.keys()]:
            shape = tuple(spec[key].shape[-3:])
            if shape != (self.image_size, self.image_size, 3):
                problems.append(f"{key} {shape} != {(self.image_size, self.image_size, 3)}")
        colors = getattr(env, "colors", None)
        if colors is not None and tuple(colors) != self.names:
            problems.append(f"goals {tuple(colors)} != skills {self.names}")
        if problems:
            raise SkillCheckpointError("pixel skills do not fit this env: " + "; ".join(problems)
                                       + " (build it with pixels=True, the skills' image_size"
                                       + (" and second_camera=True)" if "pixels_corner" in self.obs_keys else ")"))

    # ----- persistence ----------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        return {"names": list(self.names), "image_size": self.image_size, "proprio_dim": self.proprio_dim,
                "action_dim": self.action_dim, "channels": list(self.channels), "kernels": list(self.kernels),
                "feature": self.feature, "hidden": list(self.hidden), "avoid_conditioned": self.avoid_conditioned,
                "coords": self.coords, "encoder": self.encoder_kind, "second_camera": self.second_camera,
                "teacher": None if self.teacher is None else self.teacher.config(), "scene": self.scene_constants,
                **({"members": [m.config() for m in self.members]} if len(self.members) else {})}

    def save(self, directory: str | Path, *, manifest: dict | None = None) -> Path:
        """Writes ``skills.pt`` and ``manifest.json`` (``kind``, the architecture, ``observation":
        "pixels"``, ``inputs``: the keys the networks read, ``meta``, and ``manifest``)."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        return write_library(d, PIXEL_KIND, self, self.state_dict(), manifest, observation="pixels",
                             inputs=self.in_keys)

    @classmethod
    def load(cls, directory: str | Path, *, env=None, map_location="cpu") -> "PixelSkillLibrary":
        """Loads a saved library; with ``env``, checks it fits.

        Raises:
            SkillCheckpointError: missing, corrupt or incompatible files.
        """
        ckpt, man, manifest, data = read_library(directory, map_location=map_location)
        try:
            lib = cls(**data["config"], meta=manifest.get("meta"))
            lib.load_state_dict(data["state_dict"])
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise SkillCheckpointError(f"{ckpt}: not a valid pixel-skill checkpoint ({type(e).__name__}: "
                                       f"{str(e).splitlines()[0] if str(e) else e!r})") from None
        lib.manifest, lib.manifest_path = manifest, str(man)
        if env is not None:
            lib.check_env(env)
        return lib
