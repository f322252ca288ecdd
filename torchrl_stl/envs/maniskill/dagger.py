"""DAgger (teacher-student) distillation of the state-based push skills into pixel-based ones.

The pieces of ``torchrl-stl distill-pixels`` (:mod:`~torchrl_stl.recipes.distill_pixels`, whose
:class:`~torchrl_stl.recipes.distill_pixels.DistillConfig` is the ``cfg`` throughout). A privileged
teacher (the shipped reach-avoid push skills, which read the cube's and the discs' positions) labels
every frame; a :class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary` student
(:func:`make_student`), which reads only the camera image, the gripper's proprioception, the goal and
the avoid set, learns to match it:

* **Collection**, in chunks of ``workers x chunk_steps`` frames (:func:`collect_chunk`): a TorchRL
  ``ParallelEnv`` of ``workers`` rendering ManiSkill processes (:func:`make_envs`; ``pixels=True``,
  ``relay=True``: a reached goal hands over to a new goal and avoid set, as skills are chained in a
  plan) runs the mixture policy (:class:`DAggerPolicy`): at every step each env follows the teacher
  with probability ``beta`` (1 for the first ``teacher_chunks`` chunks, then ``beta_decay`` per
  chunk), else the student. Every frame records the teacher's action (on the detoured features, as
  SkillEnv runs it) and the value targets: the teacher critic's reach values, 1 for the disc the
  cube is in.
* **Storage**: each chunk is committed as a memory-mapped TensorDict (``data/cNNNNN/``, uint8
  frames), and all of them feed a TorchRL ``TensorDictReplayBuffer`` over a ``LazyMemmapStorage``
  (``buffer/``, rebuilt from the committed chunks when a run resumes: :func:`replay_buffer`).
* **Learning**, after each chunk: ``updates_per_chunk`` minibatch steps (:func:`distill_update`) of
  ``action_weight * MSE(student action, teacher action) + value_weight * MSE(student values, value
  targets)`` on images shifted at random by up to ``shift`` pixels (:func:`random_shift`); with
  ``head="scene"`` (the student estimates the scene and acts through the frozen teacher, see
  :class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary`) plus ``scene_weight`` times the
  squared error of its scene estimate against the simulator's, each quantity in units of
  :data:`SCENE_SCALE`; with ``encoder="keypoints"`` plus ``keypoint_weight`` times the cross-entropy of
  each keypoint's heat map against a Gaussian around where its object projects in the camera
  (:func:`keypoint_targets`), which keeps every map on its own object.

Before learning on a fresh chunk, the student's agreement with the teacher on it is logged
(:func:`agreement`: the fraction of its frames where the two actions are within
:data:`AGREE_RADIUS` of each other, in L2; ``value_mae``; with the scene head ``cube_err_cm`` and
``disc_err_cm``, the median errors of the estimated cube and disc centres in the plane).
"""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.envs import ParallelEnv

from ...seeding import derive_seed
from .layout import SCENE_DIM, detour_features, policy_camera_pixels, scene_of
from .pixel_skills import PixelSkillLibrary
from .task import CAMERAS, POLICY_CAMERA
from .wrapper import ManiSkillZonesEnv

__all__ = ["DAggerPolicy", "dagger_policy", "make_student", "start_from", "worker_env", "make_envs", "collect_chunk",
           "agreement", "random_shift", "scene_scale", "keypoint_targets", "distill_update", "replay_buffer", "AGREE_RADIUS",
           "SCENE_SCALE", "DATA", "BUFFER"]

DATA, BUFFER = "data", "buffer"
AGREE_RADIUS = 0.25  # actions within this L2 distance of the teacher's count as agreeing
# the scene loss's units (scene_of's layout): 5 mm for the cube in the plane (what the pushes hinge on), 2 cm for
# its height and the discs, 0.5 for the yaw's sin/cos, 0.1 m/s
SCENE_SCALE = (0.005, 0.005, 0.02, 0.5, 0.5, 0.1, 0.1)  # then 0.02 per disc coordinate
_POLICY_KEYS = ("pixels", "proprio", "observation", "goal", "avoid", "inside", "cube_pos", "zone_pos")
_KEEP = ("pixels", "pixels_corner", "proprio", "goal", "avoid", "teacher_action", "value_target", "teacher_acted",
         "observation")


def worker_env(seed: int, *, image_size: int, max_steps: int, avoid_prob: float, workspace: bool, num_envs: int = 1,
                second_camera: bool = False, **kwargs):
    return ManiSkillZonesEnv(num_envs, goal="random", avoid="random" if avoid_prob > 0 else None,
                             avoid_prob=avoid_prob, pixels=True, image_size=image_size, relay=True,
                             second_camera=second_camera,
                             workspace=True if workspace else None, max_episode_steps=max_steps, seed=seed, **kwargs)


def make_envs(cfg):
    """``workers`` rendering processes (a ``ParallelEnv``) or, on CUDA, one GPU simulator of ``workers`` envs."""
    make = functools.partial(worker_env, image_size=cfg.image_size, max_steps=cfg.max_steps,
                             avoid_prob=cfg.avoid_prob, workspace=cfg.workspace, second_camera=cfg.second_camera)
    if torch.device(cfg.device).type == "cuda":
        return make(cfg.seed, num_envs=cfg.workers, sim_backend="physx_cuda")
    return ParallelEnv(cfg.workers, [functools.partial(make, cfg.seed + i) for i in range(cfg.workers)],
                       serial_for_single=True)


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


def dagger_policy(student, teacher) -> DAggerPolicy:
    """The collection policy of ``student`` and ``teacher`` with ManiSkillZonesEnv's detour constants
    (the teacher's features detoured as the env's SkillEnv detours them)."""
    return DAggerPolicy(student, teacher, goal_select=teacher.goal_select,  # the env's detour constants
                        clearance=ManiSkillZonesEnv.detour_clearance, pass_radius=ManiSkillZonesEnv.detour_pass,
                        generator=torch.Generator())


def collect_chunk(cfg, envs, policy: DAggerPolicy, chunk: int) -> TensorDict:
    """One chunk: the envs reseeded from the chunk index and reset, ``chunk_steps`` steps each."""
    envs.set_seed(derive_seed(cfg.seed, "distill-chunk", chunk))
    policy.gen.manual_seed(derive_seed(cfg.seed, "distill-policy", chunk))
    policy.beta = cfg.beta(chunk)
    roll = envs.rollout(cfg.chunk_steps, policy, break_when_any_done=False)
    return roll.select(*_KEEP, strict=False).reshape(-1).to("cpu").clone()  # stored on the CPU


def agreement(student, data: TensorDict) -> dict:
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


def distill_update(student, opt, batch: TensorDict, cfg) -> float:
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


def replay_buffer(out: Path, cfg, chunks_done: int) -> TensorDictReplayBuffer:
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


def make_student(cfg, teacher):
    """The pixel student of ``teacher`` (:class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary`),
    built as ``cfg`` (a :class:`~torchrl_stl.recipes.distill_pixels.DistillConfig`) says, with its
    skills' ``meta``; started from the learned weights of the pixel skills in ``cfg.init`` where set
    (:func:`start_from`: a continued distillation, recorded in ``meta["init"]`` with that run's cost).

    Raises:
        ValueError: a teacher that is not state-based reach-avoid push skills; an ``init`` of another
            architecture.
        SkillCheckpointError: a missing or corrupt ``init``.
    """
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
        start_from(student, start, cfg.init)
    return student


def start_from(student: PixelSkillLibrary, start: PixelSkillLibrary, path: str) -> None:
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
