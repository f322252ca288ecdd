"""Recipe: distil the state-based ManiSkill push skills into pixel-based ones (``torchrl-stl distill-pixels``).

DAgger (teacher-student). A privileged teacher (the shipped reach-avoid push skills, which read the
cube's and the discs' positions) labels every frame; a :class:`~torchrl_stl.envs.maniskill.pixel_skills.
PixelSkillLibrary` student, which reads only the camera image, the gripper's proprioception, the
goal and the avoid set, learns to match it:

* **Collection**, in chunks of ``workers x chunk_steps`` frames: a TorchRL ``ParallelEnv`` of
  ``workers`` rendering ManiSkill processes (``pixels=True``, ``relay=True``: a reached goal hands
  over to a new goal and avoid set, as skills are chained in a plan) runs the mixture policy: at
  every step each env follows the teacher with probability ``beta`` (1 for the first
  ``teacher_chunks`` chunks, then ``beta_decay`` per chunk), else the student. Every frame records
  the teacher's action (on the detoured features, as SkillEnv runs it) and the value targets: the
  teacher critic's reach values, 1 for the disc the cube is in.
* **Storage**: each chunk is committed as a memory-mapped TensorDict (``data/cNNNNN/``, uint8
  frames), and all of them feed a TorchRL ``TensorDictReplayBuffer`` over a ``LazyMemmapStorage``
  (``buffer/``, rebuilt from the committed chunks when a run resumes).
* **Learning**, after each chunk: ``updates_per_chunk`` minibatch steps of
  ``action_weight * MSE(student action, teacher action) + value_weight * MSE(student values, value
  targets)`` on images shifted at random by up to ``shift`` pixels (:func:`random_shift`); with
  ``head="scene"`` (the student estimates the scene and acts through the frozen teacher, see
  :class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary`) plus ``scene_weight`` times the
  squared error of its scene estimate against the simulator's, each quantity in units of
  :data:`SCENE_SCALE`; with ``encoder="keypoints"`` plus ``keypoint_weight`` times the cross-entropy of
  each keypoint's heat map against a Gaussian around where its object projects in the camera
  (:func:`keypoint_targets`), which keeps every map on its own object.

Before learning on a fresh chunk, the student's agreement with the teacher on it is logged
(``agreement``: the fraction of its frames where the two actions are within 0.25 of each other, in
L2; ``value_mae``; with the scene head ``cube_err_cm`` and ``disc_err_cm``, the median errors of the
estimated cube and disc centres in the plane). Every ``eval_every`` chunks the student is evaluated alone
(:func:`~torchrl_stl.recipes.skill_evaluation.evaluate_skills` on fresh placements).

A continued distillation (``init``: a pixel skills folder of the same architecture) starts the student
from that folder's learned weights, keeps the config's teacher, and records the folder and its run's
cost in the new skills' ``meta["init"]`` (``total_training_wall_s`` adds up the whole chain of runs).
``configs/maniskill_pixels_chains.json`` continues the shipped skills on long relayed episodes, the
state distribution of a plan's chained pushes.

Resumable: ``checkpoint.pt`` (student, optimiser, counters, history, RNG states) is written after
every chunk's updates; a resumed run drops chunks committed after it and re-collects them. Every
chunk's envs are reseeded from the chunk index, so a resumed run collects what an uninterrupted one
would.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.envs import ParallelEnv

from ..configs import count, option
from ..envs.maniskill import (
    CAMERAS,
    POLICY_CAMERA,
    SCENE_DIM,
    ManiSkillZonesEnv,
    detour_features,
    policy_camera_pixels,
    scene_of,
)
from ..envs.maniskill.pixel_skills import ENCODERS, PixelSkillLibrary
from ..progress import progress_bar
from ..seeding import derive_seed
from .collection import write_memmap
from .common import config_from_json, device_option, resolve_device
from .loading import load_skills
from .training import SkillTrainingRun, run_folder

__all__ = ["DistillConfig", "load_distill_config", "distill_pixels", "DAggerPolicy", "random_shift", "RECIPE"]

log = logging.getLogger(__name__)

RECIPE = "torchrl_stl.recipes.distill_pixels"
DATA, BUFFER = "data", "buffer"
AGREE_RADIUS = 0.25  # actions within this L2 distance of the teacher's count as agreeing
HEADS = ("direct", "scene")
# the scene loss's units (scene_of's layout): 5 mm for the cube in the plane (what the pushes hinge on), 2 cm for
# its height and the discs, 0.5 for the yaw's sin/cos, 0.1 m/s
SCENE_SCALE = (0.005, 0.005, 0.02, 0.5, 0.5, 0.1, 0.1)  # then 0.02 per disc coordinate


@dataclass
class DistillConfig:
    """Options of :func:`distill_pixels` (``configs/maniskill_pixels.json`` holds the shipped run's)."""

    teacher: str | None = option(None, help="state-based reach-avoid skills (default: the shipped ManiSkill ones)")
    init: str | None = None  # pixel skills folder whose weights start the student (a continued distillation)
    image_size: int = option(64, parse=count(16, 512), help="camera image side, pixels (default 64)")
    workers: int = option(2, parse=count(1, 4096), help=(
        "rendering processes (default 2); with --device cuda the envs of the one GPU simulator"))
    chunk_steps: int = 250  # steps per worker and chunk
    chunks: int = option(120, parse=count(1),  # total_frames = chunks * workers * chunk_steps
                         help="chunks of workers x chunk_steps frames")
    teacher_chunks: int = 8  # chunks where the teacher acts alone (beta = 1)
    beta_decay: float = 0.9  # beta per chunk after those
    beta_min: float = 0.0
    max_steps: int = 100  # episode length (relay: several pushes per episode)
    avoid_prob: float = 0.5
    workspace: bool = True
    updates_per_chunk: int = 150
    batch: int = 128
    lr: float = 3e-4
    head: str = "direct"  # "direct": learn actions and values outright; "scene": estimate the scene
    coords: bool = False  # CoordConv inputs (encoder "conv")
    encoder: str = "conv"  # "conv": convolutions and a linear layer; "keypoints": spatial-softmax keypoints (head "scene")
    action_weight: float = 1.0
    value_weight: float = 1.0
    scene_weight: float = 1.0  # head="scene" only
    keypoint_weight: float = 0.0  # encoder="keypoints": cross-entropy of each heat map against its object's place
    hold_backoff: float = 0.0  # head="scene": metres the hold backs the gripper off the cube (PixelSkillLibrary.hold_action)
    second_camera: bool = False  # encoder="keypoints": also read the corner camera's image (pixels_corner)
    shift: int = 4  # random-shift augmentation of the training images, pixels (0: none)
    channels: tuple = (32, 64, 64)
    kernels: tuple = (5, 3, 3)
    feature: int = 256
    hidden: tuple = (256, 256)
    seed: int = option(0)
    threads: int = 2  # learner threads (the command sets them)
    eval_every: int = 20  # chunks between evaluations of the student alone (0: only at the end)
    eval_episodes: int = 10  # per colour
    eval_max_steps: int = 50
    early_stop_success: float | None = None
    logger: str = "csv"
    env_name: str = "maniskill"
    device: str = option("cpu", parse=device_option, metavar="DEVICE", help=(  # "cuda": ManiSkill's GPU simulator
        "where the student, the teacher and the simulator run: cpu (default: the config's, else cpu; ParallelEnv "
        "rendering workers) or cuda (ManiSkill's GPU simulator and renderer)"))

    @property
    def env(self) -> dict:
        """The low-level env config of the student (its skills' ``meta["env"]``)."""
        extra = {"second_camera": True} if self.second_camera else {}
        return {"pixels": True, "image_size": int(self.image_size), **extra}

    @property
    def frames_per_chunk(self) -> int:
        return self.workers * self.chunk_steps

    @property
    def total_frames(self) -> int:
        return self.chunks * self.frames_per_chunk

    def validate(self) -> None:
        for name in ("image_size", "workers", "chunk_steps", "chunks", "max_steps", "updates_per_chunk", "batch",
                     "threads", "eval_episodes", "eval_max_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("beta_decay", "beta_min", "avoid_prob"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.image_size < 16:
            raise ValueError(f"image_size must be >= 16, got {self.image_size}")
        for name in ("action_weight", "value_weight", "scene_weight", "keypoint_weight", "hold_backoff"):
            if float(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, got {self.head!r}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        if self.encoder == "keypoints" and self.head != "scene":
            raise ValueError("encoder 'keypoints' feeds the scene head: set head to 'scene'")
        if self.second_camera and self.encoder != "keypoints":
            raise ValueError("second_camera feeds the keypoint scene head: set encoder to 'keypoints' (and head to 'scene')")

    def beta(self, chunk: int) -> float:
        """Probability that the teacher acts in chunk ``chunk``."""
        if chunk < self.teacher_chunks:
            return 1.0
        return max(self.beta_min, self.beta_decay ** (chunk - self.teacher_chunks + 1))


def load_distill_config(path: str | None, **overrides) -> DistillConfig:
    """A :class:`DistillConfig` from a JSON file plus non-``None`` overrides (validated)."""
    cfg = config_from_json(DistillConfig, path, **overrides)
    cfg.validate()
    return cfg


def _worker_env(seed: int, *, image_size: int, max_steps: int, avoid_prob: float, workspace: bool, num_envs: int = 1,
                second_camera: bool = False, **kwargs):
    return ManiSkillZonesEnv(num_envs, goal="random", avoid="random" if avoid_prob > 0 else None,
                             avoid_prob=avoid_prob, pixels=True, image_size=image_size, relay=True,
                             second_camera=second_camera,
                             workspace=True if workspace else None, max_episode_steps=max_steps, seed=seed, **kwargs)


_POLICY_KEYS = ("pixels", "proprio", "observation", "goal", "avoid", "inside", "cube_pos", "zone_pos")


class DAggerPolicy(TensorDictModuleBase):
    """The collection policy: per env and step, the teacher's action with probability ``beta``, else
    the student's; writes ``action``, the labels ``teacher_action`` and ``value_target`` and
    ``teacher_acted``.

    Args:
        student: the :class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary`.
        teacher: the state-based skills (reach-avoid, goal-position blocks).
        goal_select, clearance, pass_radius: the detour of the teacher's features (the env's).
        generator: draws the teacher-or-student choice.
    """

    in_keys = list(_POLICY_KEYS)
    out_keys = ["action", "teacher_action", "value_target", "teacher_acted"]

    def __init__(self, student, teacher, *, goal_select, clearance: float, pass_radius: float,
                 generator: torch.Generator, beta: float = 1.0):
        super().__init__()
        self.student, self.teacher, self.beta, self.gen = student, teacher, float(beta), generator
        self.in_keys = [*_POLICY_KEYS, *(k for k in getattr(student, "obs_keys", ()) if k not in _POLICY_KEYS)]
        self.detour = functools.partial(detour_features, goal_select=goal_select, clearance=clearance,
                                        pass_radius=pass_radius)

    @torch.no_grad()
    def forward(self, tensordict):
        shape = tensordict.batch_size
        td = tensordict.reshape(-1)
        goal = td["goal"]
        avoid = td.get("avoid", None)
        if avoid is None:  # no avoid sets in this env: the empty one
            avoid = torch.zeros_like(goal)
            td.set("avoid", avoid)
        teacher = self.teacher.act(self.detour(td, goal, avoid), goal, avoid)
        values = torch.where(td["inside"], torch.ones_like(goal), self.teacher.values(td["observation"]))
        use_teacher = (torch.rand(goal.shape[0], generator=self.gen) < self.beta).to(goal.device)
        if bool(use_teacher.all()):
            action = teacher
        else:
            student = self.student.act(td.select(*self.student.obs_keys), goal, avoid)
            action = torch.where(use_teacher[:, None], teacher, student)
        td.set("action", action)
        td.set("teacher_action", teacher)
        td.set("value_target", values)
        td.set("teacher_acted", use_teacher)
        return td.reshape(shape)


def distill_pixels(cfg: DistillConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
                   note: Callable[[str], None] | None = None) -> dict:
    """Distils the pixel push skills; returns the final metrics. Writes ``checkpoint.pt``, ``data/``,
    ``buffer/``, ``skills/`` (the student, with its manifest) and ``logs/`` to ``out`` (locked while it runs).

    Raises:
        RunLockError: another live run writes ``out``.
        SkillCheckpointError: ``resume`` with a corrupt checkpoint or one of other settings.
    """
    cfg.validate()
    cfg = dataclasses.replace(cfg, device=str(resolve_device(cfg.device)))
    with run_folder(out, cfg, recipe=RECIPE, command="distill-pixels", resume=resume, note=note) as ck:
        return _distill(cfg, Path(out), ck, progress=progress)


def _setup(cfg: DistillConfig):
    teacher = load_skills(cfg.teacher, env="maniskill") if cfg.teacher else load_skills(env="maniskill")
    if not getattr(teacher, "avoid_conditioned", False) or getattr(teacher, "goal_select", None) is None:
        raise ValueError("the teacher must be state-based reach-avoid push skills (goal-position blocks)")
    start = PixelSkillLibrary.load(cfg.init) if cfg.init else None  # SkillCheckpointError: missing or corrupt
    meta = {"env_name": "maniskill", "env": cfg.env, "teacher": cfg.teacher or "shipped maniskill reach_avoid",
            "gamma": teacher.meta.get("gamma"), "defaults": teacher.meta.get("defaults", {})}
    if start is not None:  # what the student starts from, with that run's cost (a distillation budget adds up)
        man = start.manifest or {}
        meta["init"] = {"skills": str(cfg.init), **{k: man[k] for k in ("git_commit", "frames", "updates",
                                                                        "training_wall_s") if k in man}}
        meta["init"]["total_training_wall_s"] = float(man.get("training_wall_s", 0.0)) + float(
            (start.meta or {}).get("init", {}).get("total_training_wall_s", 0.0))
    if cfg.workspace:
        meta["workspace"] = teacher.meta.get("workspace")
    scene = {"clearance": ManiSkillZonesEnv.detour_clearance, "pass_radius": ManiSkillZonesEnv.detour_pass,
             "backoff": float(cfg.hold_backoff)}
    student = PixelSkillLibrary(teacher.names, image_size=cfg.image_size, action_dim=teacher.action_dim,
                                channels=cfg.channels, kernels=cfg.kernels, feature=cfg.feature, hidden=cfg.hidden,
                                avoid_conditioned=True, coords=cfg.coords, encoder=cfg.encoder,
                                second_camera=cfg.second_camera,
                                teacher=teacher if cfg.head == "scene" else None,
                                scene=scene if cfg.head == "scene" else None,
                                meta={k: v for k, v in meta.items() if v is not None})
    if start is not None:
        _start_from(student, start, cfg.init)
    return teacher, student


def _start_from(student: PixelSkillLibrary, start: PixelSkillLibrary, path: str) -> None:
    """Copies ``start``'s learned weights into ``student``; their architectures must agree (``ValueError``
    naming the first difference), except that a one-camera ``start`` may start a two-camera student
    (:func:`_add_second_camera`). The frozen teacher inside stays the config's (the one that labels the
    frames), and so do the scene constants."""
    if len(start.members):
        raise ValueError(f"init {path}: an ensemble of scene estimates (PixelSkillLibrary.with_members); "
                         "continue one of its members instead")
    mine, theirs = student.config(), dict(start.config())
    theirs.setdefault("second_camera", False)
    widened = mine["second_camera"] and not theirs["second_camera"]
    for key in mine:
        if key not in ("scene", *(["second_camera"] if widened else [])) and mine[key] != theirs.get(key):
            raise ValueError(f"init {path}: its {key} is {theirs.get(key)!r}, the config's {mine[key]!r}; "
                             "a continued distillation needs the same architecture and teacher")
    learned = {k: v for k, v in start.state_dict().items() if not k.startswith("teacher.")}
    if widened:
        learned = _add_second_camera(learned, student)
    missing, unexpected = student.load_state_dict(learned, strict=False)
    assert not unexpected and all(k.startswith("teacher.") for k in missing), (missing, unexpected)


def _add_second_camera(learned: dict, student: PixelSkillLibrary) -> dict:
    """One camera's learned weights widened to a two-camera student that computes the same estimate:
    the corner encoder starts as a copy of the policy camera's (its colour detectors; its heat-map
    loss then moves its maps onto the objects as that camera sees them), the scene MLP's first layer
    gets zero weights for the corner keypoints (their columns sit between the policy camera's and the
    proprioception's), and its last layer zero rows for the disc corrections."""
    out = dict(learned)
    for key, value in learned.items():
        if key.startswith("encoder."):
            out["encoder_corner." + key[len("encoder."):]] = value.clone()
    layers = sorted({key.rsplit(".", 1)[0] for key in learned if key.startswith("scene_head.")},
                    key=lambda name: int(name.split(".")[1]))
    first, last = layers[0], layers[-1]
    target = student.state_dict()
    seen = 3 * (1 + student.k)
    w = torch.zeros_like(target[first + ".weight"])
    w[:, :seen], w[:, 2 * seen:] = learned[first + ".weight"][:, :seen], learned[first + ".weight"][:, seen:]
    out[first + ".weight"] = w
    for name in ("weight", "bias"):
        grown = torch.zeros_like(target[f"{last}.{name}"])
        grown[:SCENE_DIM] = out[f"{last}.{name}"]  # (already widened where the MLP has one layer)
        out[f"{last}.{name}"] = grown
    return out


def _make_envs(cfg: DistillConfig):
    """``workers`` rendering processes (a ``ParallelEnv``) or, on CUDA, one GPU simulator of ``workers`` envs."""
    make = functools.partial(_worker_env, image_size=cfg.image_size, max_steps=cfg.max_steps,
                             avoid_prob=cfg.avoid_prob, workspace=cfg.workspace, second_camera=cfg.second_camera)
    if torch.device(cfg.device).type == "cuda":
        return make(cfg.seed, num_envs=cfg.workers, sim_backend="physx_cuda")
    return ParallelEnv(cfg.workers, [functools.partial(make, cfg.seed + i) for i in range(cfg.workers)],
                       serial_for_single=True)


_KEEP = ("pixels", "pixels_corner", "proprio", "goal", "avoid", "teacher_action", "value_target", "teacher_acted",
         "observation")


def _collect_chunk(cfg: DistillConfig, envs, policy: DAggerPolicy, chunk: int) -> TensorDict:
    """One chunk: the envs reseeded from the chunk index and reset, ``chunk_steps`` steps each."""
    envs.set_seed(derive_seed(cfg.seed, "distill-chunk", chunk))
    policy.gen.manual_seed(derive_seed(cfg.seed, "distill-policy", chunk))
    policy.beta = cfg.beta(chunk)
    roll = envs.rollout(cfg.chunk_steps, policy, break_when_any_done=False)
    return roll.select(*_KEEP, strict=False).reshape(-1).to("cpu").clone()  # stored on the CPU


def _agreement(student, data: TensorDict) -> dict:
    """The student's agreement with the teacher's labels on ``data`` (frames it has not trained on)."""
    student.eval()
    dev = next(student.parameters()).device
    with torch.no_grad():
        outs = [{key: v.cpu() for key, v in student.outputs(part.select(*student.obs_keys).to(dev),
                                                              part["goal"].to(dev), part["avoid"].to(dev)).items()}
                for part in data.split(256)]
    student.train()
    a, v = torch.tanh(torch.cat([o["action"] for o in outs])), torch.cat([o["values"] for o in outs]).clamp(0, 1)
    dist = (a - data["teacher_action"]).norm(dim=-1)
    row = {"agreement": float((dist < AGREE_RADIUS).float().mean()), "action_mse": float(dist.pow(2).mean()),
           "value_mae": float((v - data["value_target"]).abs().mean())}
    if "scene" in outs[0]:
        est, true = torch.cat([o["scene"] for o in outs]), scene_of(data["observation"])
        row["cube_err_cm"] = 100 * float((est[:, :2] - true[:, :2]).norm(dim=-1).median())
        discs = (est[:, SCENE_DIM:] - true[:, SCENE_DIM:]).unflatten(-1, (-1, 2)).norm(dim=-1)
        row["disc_err_cm"] = 100 * float(discs.median())
        row["disc_err_max_cm"] = 100 * float(discs.median(0).values.max())  # the worst disc's median
    return row


def random_shift(pixels: torch.Tensor, shift: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Each image of ``pixels`` (uint8 ``[N, H, W, 3]``) translated by a random whole number of pixels
    in ``[-shift, shift]`` along each axis, the border repeated (DrQ's augmentation)."""
    if shift <= 0:
        return pixels
    n, h, w, _ = pixels.shape
    padded = torch.nn.functional.pad(pixels.permute(0, 3, 1, 2).float(), (shift,) * 4, mode="replicate")
    oy, ox = torch.randint(0, 2 * shift + 1, (2, n, 1), generator=generator)
    rows, cols = oy + torch.arange(h), ox + torch.arange(w)                            # [N, H], [N, W]
    out = padded[torch.arange(n)[:, None, None, None], torch.arange(3)[None, :, None, None],
                 rows[:, None, :, None], cols[:, None, None, :]]
    return out.to(torch.uint8).permute(0, 2, 3, 1)


def scene_scale(k: int) -> torch.Tensor:
    """:data:`SCENE_SCALE` for ``k`` discs: ``[7 + 2 k]``."""
    return torch.tensor(SCENE_SCALE + (0.02,) * (2 * k))


def keypoint_targets(observation: torch.Tensor, image_size: int, stride: int, shape: tuple[int, int],
                     sigma: float = 1.0, camera=POLICY_CAMERA) -> torch.Tensor:
    """Where each keypoint's heat map should put its mass: ``[N, 1 + k, h, w]`` Gaussians (``sigma``
    cells) around the map cell the cube's centre (then each disc's, on the table) projects to in the
    camera (default the policy camera; :func:`~torchrl_stl.envs.maniskill.policy_camera_pixels`; a
    hidden object too)."""
    scene = scene_of(observation)
    discs = scene[:, SCENE_DIM:].unflatten(-1, (-1, 2))
    discs = torch.cat([discs, torch.full_like(discs[..., :1], 1e-3)], -1)
    uv = policy_camera_pixels(torch.cat([scene[:, None, :3], discs], 1), image_size, camera)  # [N, 1 + k, 2]
    h, w = shape
    cell = ((uv - 0.5) / stride).clamp(-1.0, max(h, w))  # map cell j is centred on pixel stride * j
    cols, rows = torch.arange(w, dtype=uv.dtype, device=uv.device), torch.arange(h, dtype=uv.dtype, device=uv.device)
    d2 = (rows[:, None] - cell[..., 1, None, None]) ** 2 + (cols[None, :] - cell[..., 0, None, None]) ** 2
    t = torch.exp(-d2 / (2 * sigma**2))
    return t / t.sum((-2, -1), keepdim=True)


def _update(student, opt, batch: TensorDict, cfg: DistillConfig) -> float:
    batch = batch.to(cfg.device)
    seen = batch.select(*student.obs_keys)
    for key in [k for k in student.obs_keys if k.startswith("pixels")]:
        seen[key] = random_shift(batch[key], cfg.shift)
    out = student.outputs(seen, batch["goal"], batch["avoid"])
    loss = cfg.action_weight * (torch.tanh(out["action"]) - batch["teacher_action"]).pow(2).sum(-1).mean() \
        + cfg.value_weight * (out["values"] - batch["value_target"]).pow(2).mean()
    if "scene" in out:
        err = (out["scene"] - scene_of(batch["observation"])) / scene_scale(student.k).to(out["scene"].device)
        loss = loss + cfg.scene_weight * err.pow(2).mean()
    if cfg.keypoint_weight > 0:  # each camera's heat maps against where the objects project in it
        for key, camera in (("maps", CAMERAS["pixels"]), ("maps_corner", CAMERAS["pixels_corner"])):
            if key in out:
                target = keypoint_targets(batch["observation"], student.image_size, student.encoder.stride,
                                          tuple(out[key].shape[-2:]), camera=camera)
                loss = loss - cfg.keypoint_weight * (target * out[key]).sum((-2, -1)).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    return loss.item()


def _buffer(out: Path, cfg: DistillConfig, chunks_done: int) -> TensorDictReplayBuffer:
    """The replay buffer over the committed chunks (rebuilt: its memmaps are scratch)."""
    shutil.rmtree(out / BUFFER, ignore_errors=True)
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(cfg.total_frames, scratch_dir=str(out / BUFFER)),
                                batch_size=cfg.batch)
    for c in range(chunks_done):
        rb.extend(TensorDict.load_memmap(str(out / DATA / f"c{c:05d}")))
    for stray in sorted((out / DATA).glob("c*")) if (out / DATA).is_dir() else []:
        if not stray.name[1:].isdigit() or int(stray.name[1:]) >= chunks_done:  # after the checkpoint
            shutil.rmtree(stray)
    return rb


def _commit_chunk(out: Path, chunk: int, data: TensorDict) -> None:
    (out / DATA).mkdir(exist_ok=True)
    write_memmap(data, out / DATA / f"c{chunk:05d}")


def _distill(cfg: DistillConfig, out: Path, ck: dict | None, *, progress: bool) -> dict:
    torch.manual_seed(cfg.seed)
    teacher, student = _setup(cfg)
    teacher.to(cfg.device), student.to(cfg.device)  # built on the CPU: the same start on every device
    opt = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    run = SkillTrainingRun(out, cfg, student, parts={"student": student, "optim": opt}, generators={"gen": gen},
                           state={"frames": 0, "chunks": 0, "updates": 0, "wall_s": 0.0, "collect_s": 0.0,
                                  "learn_s": 0.0, "history": []},
                           recipe=RECIPE, command="torchrl-stl distill-pixels",
                           eval_kwargs={"max_steps": cfg.eval_max_steps, "avoid_prob": cfg.avoid_prob})
    run.resume(ck)
    state = run.state
    rb = _buffer(out, cfg, state["chunks"])
    envs = _make_envs(cfg)
    policy = DAggerPolicy(student, teacher, goal_select=teacher.goal_select,  # the env's detour constants
                          clearance=ManiSkillZonesEnv.detour_clearance, pass_radius=ManiSkillZonesEnv.detour_pass,
                          generator=torch.Generator())
    bar = progress_bar(total=cfg.total_frames, initial=state["frames"], desc="distill", unit="frame",
                       disable=not progress, dynamic_ncols=True)
    run.start_clock()
    stopped = None
    try:
        while state["chunks"] < cfg.chunks and stopped is None:
            c = state["chunks"]
            t0 = time.perf_counter()
            data = _collect_chunk(cfg, envs, policy, c)
            t1 = time.perf_counter()
            row = {"frames": state["frames"] + data.shape[0], "chunk": c, "beta": cfg.beta(c),
                   **_agreement(student, data)}
            _commit_chunk(out, c, data)
            rb.extend(data)
            losses = [_update(student, opt, rb.sample(), cfg) for _ in range(cfg.updates_per_chunk)]
            t2 = time.perf_counter()
            state.update(frames=row["frames"], chunks=c + 1, updates=state["updates"] + len(losses))
            state["collect_s"] += t1 - t0
            state["learn_s"] += t2 - t1
            row.update(loss=sum(losses) / len(losses), collect_fps=data.shape[0] / (t1 - t0),
                       updates_per_s=len(losses) / (t2 - t1), wall_s=run.tick())
            if (cfg.eval_every and (c + 1) % cfg.eval_every == 0) or c + 1 == cfg.chunks:
                previous = run.last_eval()
                row.update(run.evaluate(200_000 + c))
                stopped = run.early_stop(previous, row)
            state["history"].append(row)
            run.log(row, state["frames"])
            bar.update(data.shape[0])
            bar.set_postfix(agree=f"{row['agreement']:.2f}", beta=f"{row['beta']:.2f}",
                            eval_min=f"{run.last_eval().get('eval_success_min', float('nan')):.2f}")
            run.save_checkpoint()
    finally:
        bar.close()
        envs.close()
    state["stopped"] = stopped or f"budget of {cfg.chunks} chunks reached"
    run.save(state["stopped"], frames=state["frames"], updates=state["updates"], chunks=state["chunks"],
             collect_s=state["collect_s"], learn_s=state["learn_s"],
             dataset_bytes=sum(p.stat().st_size for p in (out / DATA).rglob("*") if p.is_file()))
    return {**run.last_eval(), "frames": state["frames"], "wall_s": state["wall_s"],
            "agreement": state["history"][-1]["agreement"] if state["history"] else None}
