"""TD3 + HER push-skill training with the episodes played by simulator workers (``workers >= 1``).

ManiSkill's CPU simulator runs one scene per process at a few hundred steps per second, and in
the one-process recipe the learner waits for every step. Here ``N`` Ray actors
(:class:`HERWorker`) each own a scene and play whole episodes (:func:`~torchrl_stl.envs.maniskill.her.play_episode`:
the same exploration, chaining and warm-up as one process) with the weights the learner last sent;
the learner stores them and makes ``updates_per_step`` updates per stored step, as before, while
the workers play on. So the simulation and the gradient steps overlap, and several simulators
can feed one learner.

The order is fixed: the learner takes the workers' results in turn (worker 0, 1, ..., 0, ...) and
sends each one its next call, with the current weights, before it learns from the call's
episodes. A run is therefore reproducible for a given ``workers`` and ``worker_steps``, and a
checkpoint waits for the calls in flight, stores them, saves, and gives every worker a fresh scene
seeded from the episode count, as a resumed run does: killed and resumed, a run goes on as the
uninterrupted one. The checkpoint is the one-process recipe's, so either kind of run resumes the
other's (the episodes start afresh).

    torchrl-stl train-skills --env maniskill --workers 2 --out runs/push   # --resume after a kill
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..envs.maniskill.her import HERLearner, HERSchedule, fresh_scene, next_start, play_episode, scene_seed
from ..modules.skills import SkillLibrary
from ..seeding import derive_seed
from .her_learner import HERTrainConfig, _setup, _training_run

__all__ = ["HERWorker", "train_with_workers"]


class HERWorker:
    """One simulated scene playing exploring episodes of the learner's skills (a Ray actor in the
    recipe; a plain object works the same, which the tests use).

    Args:
        cfg: the run's config (as a dict: what Ray sends).
        library: the skills' :meth:`~torchrl_stl.modules.SkillLibrary.config` (the weights come with
            every call).
        index: which worker (its scenes' seeds).

    In a Ray actor it runs one intra-op thread (:func:`~torchrl_stl.distributed.ray_session` sets
    ``OMP_NUM_THREADS=1`` for its workers).
    """

    def __init__(self, cfg: dict, library: dict, index: int):
        self.cfg, self.index = HERTrainConfig(**cfg), int(index)
        self.lib = SkillLibrary.from_config(library)
        self.lib.eval()
        self.env = self.gen = self.last = None
        self.chain = 0

    def new_scene(self, episodes: int) -> None:
        """A fresh simulator and exploration RNG, seeded from the run's episode count and this
        worker's index (children of the run's seed: :func:`~torchrl_stl.seeding.derive_seed`)."""
        scene = scene_seed(self.cfg, {"episodes": episodes})
        self.env = fresh_scene(self.cfg, self.env, derive_seed(scene, "worker", self.index))
        self.gen = torch.Generator().manual_seed(derive_seed(scene, "worker-explore", self.index))
        self.last, self.chain = None, 0

    def play(self, weights: dict, frames: int, steps: int) -> list[dict]:
        """Whole episodes of at least ``steps`` steps in all with ``weights`` (the library's
        ``state_dict``); ``frames`` is the run's frame count (the warm-up). Each record is
        :func:`~torchrl_stl.envs.maniskill.her.play_episode`'s plus ``steps`` and ``success``."""
        if self.env is None:
            raise RuntimeError("HERWorker.play before new_scene")
        self.lib.load_state_dict(weights)
        out, n = [], 0
        while n < steps:
            td, self.chain = next_start(self.cfg, self.env, self.last, self.chain, self.gen)
            self.last, record, k, success = play_episode(self.cfg, self.env, td, self.lib, self.gen, frames=frames + n)
            out.append({**record, "steps": k, "success": success})
            n += k
        return out

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


class _Pool:
    """The workers and their calls in flight, taken in a fixed turn."""

    def __init__(self, ray, cfg: HERTrainConfig, lib: SkillLibrary):
        import dataclasses

        actor = ray.remote(num_cpus=1)(HERWorker)
        cfg_dict, lib_cfg = dataclasses.asdict(cfg), lib.config()
        self.ray, self.cfg, self.lib = ray, cfg, lib
        self.workers = [actor.remote(cfg_dict, lib_cfg, w) for w in range(cfg.workers)]
        self.pending: dict[int, object] = {}
        self.turn = 0

    def _get(self, ref):
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as e:  # the worker's own exception
            raise e.as_instanceof_cause() from None

    def new_scenes(self, episodes: int) -> None:
        self._get([w.new_scene.remote(episodes) for w in self.workers])

    def submit(self, w: int, frames: int, weights=None) -> None:
        """Worker ``w``'s next call (none once the budget is in flight)."""
        left = self.cfg.total_frames - frames - len(self.pending) * self.cfg.worker_steps
        if left <= 0:
            return
        weights = weights if weights is not None else self.ray.put(self.lib.state_dict())
        self.pending[w] = self.workers[w].play.remote(weights, frames, min(self.cfg.worker_steps, left))

    def start(self, frames: int) -> None:
        weights = self.ray.put(self.lib.state_dict())
        for w in range(len(self.workers)):
            self.submit(w, frames, weights)

    def next(self, frames: int) -> list[dict] | None:
        """The next worker's episodes, in turn, after sending it its next call (``None``: nothing in flight)."""
        for _ in range(len(self.workers)):
            w, self.turn = self.turn, (self.turn + 1) % len(self.workers)
            if w in self.pending:
                ref = self.pending.pop(w)
                self.submit(w, frames)
                return self._get(ref)
        return None

    def drain(self) -> list[list[dict]]:
        """Every call in flight, in turn; none sent after them."""
        out = []
        for _ in range(len(self.workers)):
            w, self.turn = self.turn, (self.turn + 1) % len(self.workers)
            if w in self.pending:
                out.append(self._get(self.pending.pop(w)))
        self.turn = 0
        return out

    def stop(self) -> None:
        for w in self.workers:
            self.ray.kill(w)


def _ingest(learner: HERLearner, schedule: HERSchedule, episodes: list[dict]) -> None:
    """Stores a call's episodes, with the updates their steps pay for, and counts them."""
    for rec in episodes:
        learner.store_episode(rec)
        for _ in range(rec["steps"]):
            learner.step_done()
        schedule.episode_done(rec["steps"], rec["success"])


def train_with_workers(cfg: HERTrainConfig, out: str | Path, ck: dict | None, *, progress: bool) -> dict:
    """:func:`~.train_skills_her.train_skills_her` with ``cfg.workers`` simulator workers (see the
    module docstring); the same run folder, checkpoint and final metrics."""
    from ..distributed import ray_session

    torch.manual_seed(cfg.seed)
    env, lib, td3, store = _setup(cfg)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    run = _training_run(cfg, out, lib, td3, store, gen)
    run.resume(ck)
    state = run.state
    learner = HERLearner(cfg, env, td3, store, gen, state)
    env.close()  # the learner only learns; evaluations build their own env
    with ray_session(cfg.workers, cfg.ray_address) as ray:
        pool = _Pool(ray, cfg, lib)
        try:
            pool.new_scenes(state["episodes"])
            schedule = HERSchedule(cfg, run, learner, progress=progress)
            pool.start(state["frames"])
            while state["frames"] < cfg.total_frames and schedule.stopped is None:
                episodes = pool.next(state["frames"])
                if episodes is None:
                    break
                _ingest(learner, schedule, episodes)
                if schedule.checkpoint_due() and state["frames"] < cfg.total_frames and schedule.stopped is None:
                    for rest in pool.drain():
                        _ingest(learner, schedule, rest)
                    schedule.checkpoint_due()  # the drained calls count towards this checkpoint
                    run.save("in progress", frames=state["frames"], updates=state["updates"])
                    pool.new_scenes(state["episodes"])  # as a resumed run starts: both go on alike
                    pool.start(state["frames"])
            return schedule.finish()
        finally:
            pool.stop()
