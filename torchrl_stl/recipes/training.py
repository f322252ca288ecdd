"""What the skill-training recipes share: the run folder, resume, checkpoints, the library save,
logging, evaluation and early stopping (:class:`SkillTrainingRun`).

A training loop (PPO in :mod:`~torchrl_stl.recipes.skill_training`, TD3 + HER in
:mod:`~torchrl_stl.recipes.train_skills_her`) builds its env, library and learner, hands the
stateful parts to a :class:`SkillTrainingRun`, and calls it at its checkpoints and evaluations.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import torch
from torchrl.record.loggers import get_logger

from ..errors import OptionError
from ..files import load_torch_file
from ..modules.skills import SkillCheckpointError
from ..runs import CHECKPOINT, RunFolder, atomic_save, resume_mismatch, trim_csv_logs
from .skill_evaluation import evaluate_skills

__all__ = ["SkillTrainingRun", "CHECKPOINT", "checked_checkpoint", "run_folder"]

log = logging.getLogger(__name__)

# what a resumed run must share with its checkpoint: the networks' shapes and the env (the budget,
# evaluation and logging may change)
_RESUME_FIELDS = ("env_name", "env", "hidden", "activation", "goal_lidar", "inside_value", "avoid_prob", "workspace",
                  "avoid_aggregate")


class SkillTrainingRun:
    """One skill-training run in a folder: ``checkpoint.pt`` (resumable), ``skills/`` (the library
    with its manifest) and ``logs/``.

    Args:
        out: the run folder (created).
        cfg: the training config (a dataclass; stored in the checkpoint and the manifest). Its
            ``logger``, ``early_stop_success``, ``eval_episodes``, ``env``, ``env_name`` fields are read.
        lib: the :class:`~torchrl_stl.modules.SkillLibrary` being trained.
        parts: the stateful pieces to checkpoint, by name (anything with ``state_dict`` /
            ``load_state_dict``: the library, optimisers, a replay store). A part with
            ``optional = True`` may be missing from a checkpoint (it then keeps its state).
        generators: ``torch.Generator`` s to checkpoint, by name (the global torch RNG is always kept).
        state: the loop's counters and history (``frames``, ``wall_s``, ``history``, ...), replaced
            by the checkpoint's on resume.
        recipe, command: what the manifest names as the producer.
        eval_kwargs: further keyword arguments of :func:`~torchrl_stl.recipes.skill_evaluation.evaluate_skills`.
    """

    def __init__(self, out: str | Path, cfg, lib, *, parts: Mapping[str, Any], generators: Mapping[str, torch.Generator],
                 state: dict, recipe: str, command: str, eval_kwargs: dict | None = None):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.cfg, self.lib, self.parts, self.generators = cfg, lib, dict(parts), dict(generators)
        self.state, self.recipe, self.command = state, recipe, command
        self.eval_kwargs = dict(eval_kwargs or {})
        self.ckpt_path = self.out / CHECKPOINT
        self.logger = get_logger(cfg.logger, logger_name=str(self.out / "logs"), experiment_name="skills") \
            if cfg.logger else None
        self._t0 = time.perf_counter()

    # ----- resume and checkpoints ---------------------------------------------------------------
    def resume(self, ck: dict | None) -> bool:
        """With a checkpoint (:func:`run_folder`'s, checked), restores every part, the state and the
        RNGs from it; returns whether it did."""
        if ck is not None:
            try:
                for name, part in self.parts.items():
                    if name not in ck["parts"] and getattr(part, "optional", False):
                        continue  # a part older checkpoints lack (e.g. the collector's env state)
                    part.load_state_dict(ck["parts"][name])
                self.state = ck["state"]
                torch.set_rng_state(ck["rng"]["torch"])
                for name, gen in self.generators.items():
                    gen.set_state(ck["rng"][name])
            except (KeyError, TypeError, ValueError, RuntimeError) as e:
                detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                raise SkillCheckpointError(f"--resume: {self.ckpt_path} does not fit this run ({type(e).__name__}: "
                                           f"{detail}); resume with its settings or train into another --out") from None
            log.info("resumed from %s at %d frames", self.ckpt_path, self.state["frames"])
            self.trim_logs(self.state["frames"])
            return True
        return False

    def trim_logs(self, step: int) -> int:
        """Drops the CSV log rows past ``step`` (written after the checkpoint by a run that was then
        killed), so a resumed run's logs read as one run's; returns how many rows it dropped."""
        exp = getattr(self.logger, "experiment", None)
        if self.logger is None:
            return 0
        dropped = trim_csv_logs(Path(getattr(exp, "log_dir", "")) / "scalars", step)
        if dropped:
            log.info("dropped %d log rows written after the checkpoint", dropped)
        return dropped

    def start_clock(self) -> None:
        """Counts ``state["wall_s"]`` on from the checkpoint's."""
        self._t0 = time.perf_counter() - self.state["wall_s"]

    def tick(self) -> float:
        """Updates and returns ``state["wall_s"]``."""
        self.state["wall_s"] = time.perf_counter() - self._t0
        return self.state["wall_s"]

    def save_checkpoint(self) -> None:
        """Writes ``checkpoint.pt`` atomically (:func:`~torchrl_stl.runs.atomic_save`)."""
        rng = {"torch": torch.get_rng_state(), **{name: g.get_state() for name, g in self.generators.items()}}
        atomic_save({"parts": {name: part.state_dict() for name, part in self.parts.items()}, "state": self.state,
                     "rng": rng, "config": dataclasses.asdict(self.cfg), "recipe": self.recipe}, self.ckpt_path)

    def save_library(self, stopped: str, *, metrics: dict | None = None, **counts) -> None:
        """Saves the library to ``skills/`` with a manifest: the recipe, config, ``counts`` (e.g.
        ``frames``, ``batches``), wall time, why it stopped and the ``eval_`` numbers of ``metrics``
        (default: the last evaluation)."""
        metrics = self.last_eval() if metrics is None else metrics
        self.lib.save(self.out / "skills", manifest={
            "recipe": self.recipe, "command": self.command, "training_config": dataclasses.asdict(self.cfg),
            **counts, "training_wall_s": self.state["wall_s"], "stopped": stopped,
            "metrics": {k: v for k, v in metrics.items() if k.startswith("eval_")},
        })

    def save(self, stopped: str, *, metrics: dict | None = None, **counts) -> None:
        """:meth:`save_checkpoint` and :meth:`save_library`."""
        self.save_checkpoint()
        self.save_library(stopped, metrics=metrics, **counts)

    # ----- evaluation, early stop, logging ------------------------------------------------------
    def evaluate(self, seed: int) -> dict:
        """Each skill's deterministic success rate (``eval_success_<name>``), their minimum and mean."""
        self.lib.eval()
        ev = evaluate_skills(self.lib, episodes=self.cfg.eval_episodes, seed=seed, env_kwargs=dict(self.cfg.env),
                             env_name=self.cfg.env_name, device=getattr(self.cfg, "device", "cpu"),
                             **self.eval_kwargs)
        self.lib.train()
        row = {f"eval_success_{name}": r["success_rate"] for name, r in ev["skills"].items()}
        rates = list(row.values())
        row.update(eval_success_min=min(rates), eval_success_mean=sum(rates) / len(rates))
        return row

    def last_eval(self) -> dict:
        """The last history row with an evaluation (``{}`` if none)."""
        return next((r for r in reversed(self.state["history"]) if "eval_success_min" in r), {})

    def early_stop(self, previous: dict, row: dict) -> str | None:
        """Why to stop, if the worst skill reached ``cfg.early_stop_success`` in ``previous`` and
        ``row`` (two evaluations in a row); else ``None``."""
        thr, prev = self.cfg.early_stop_success, previous.get("eval_success_min")
        if thr is not None and prev is not None and min(prev, row["eval_success_min"]) >= thr:
            return f"early stop: worst skill success >= {thr} on two evaluations in a row"
        return None

    def log(self, row: dict, step: int) -> None:
        """Logs the numbers of ``row`` at ``step`` (``cfg.logger``: a TorchRL logger backend, or ``""``)."""
        if self.logger is None:
            return
        for key, val in row.items():
            if isinstance(val, (int, float)):
                self.logger.log_scalar(key, val, step=step)

    def budget_reached(self) -> str:
        return f"budget of {self.cfg.total_frames} frames reached"


ALGO_OF_RECIPE = {"torchrl_stl.recipes.skill_training": "ppo", "torchrl_stl.recipes.train_skills_her": "her"}
# recipe modules renamed since (their functions are exported by name from torchrl_stl.recipes): run
# folders and manifests written before keep the old module path
RENAMED_RECIPES = {"torchrl_stl.recipes.train_skills": "torchrl_stl.recipes.skill_training",
                   "torchrl_stl.recipes.train_dynamics": "torchrl_stl.recipes.dynamics_training",
                   "torchrl_stl.recipes.collect": "torchrl_stl.recipes.collection"}


def checked_checkpoint(path: Path, cfg, recipe: str) -> dict:
    """The skill-training checkpoint in ``path``, checked to be ``recipe``'s, with the networks and
    env of ``cfg``.

    Raises:
        SkillCheckpointError: a truncated or foreign file, another recipe's run (PPO vs TD3 + HER),
            or other settings (the message names the file and each differing field).
    """
    ck = load_torch_file(path, SkillCheckpointError, what="train-skills checkpoint",
                         keys=("parts", "state", "rng", "config"), weights_only=False)
    saved, now = ck["config"], dataclasses.asdict(cfg)
    if not isinstance(saved, dict):
        raise SkillCheckpointError(f"{path}: not a train-skills checkpoint (its config is not a dict)")
    theirs = ck.get("recipe") or ("torchrl_stl.recipes.train_skills_her" if "her_ratio" in saved
                                  else "torchrl_stl.recipes.skill_training")
    theirs = RENAMED_RECIPES.get(theirs, theirs)
    if theirs != recipe:
        raise SkillCheckpointError(
            f"--resume: {path} is a {ALGO_OF_RECIPE.get(theirs, theirs)} run (env {saved.get('env_name')!r}), "
            f"not {ALGO_OF_RECIPE.get(recipe, recipe)} (env {now.get('env_name')!r}); resume it with its "
            f"--env / --algo or train into another --out")
    diff = resume_mismatch(saved, now, _RESUME_FIELDS)
    if diff:
        raise SkillCheckpointError(f"--resume: {path} was trained with other settings: {', '.join(diff)}; "
                                   f"resume with its settings or train into another --out")
    return ck


@contextlib.contextmanager
def run_folder(out: str | Path, cfg, *, recipe: str, command: str, resume: bool,
               note: Callable[[str], None] | None = None) -> Iterator[dict | None]:
    """A skill-training run folder, locked while the run writes it (:class:`~torchrl_stl.runs.RunFolder`).

    Yields the checked checkpoint to resume from (:func:`checked_checkpoint`), or ``None``: without
    ``resume``, or with ``resume`` and no checkpoint, which ``note`` says in one line (default: logged
    at WARNING). Everything is checked before any env or network is built.

    Raises:
        OptionError: ``out`` is a file.
        RunLockError: another live run is writing ``out``.
        SkillCheckpointError: see :func:`checked_checkpoint`.
    """
    with RunFolder(out, command=command, note=note or log.warning, error=OptionError) as run:
        yield run.resume_or_fresh(resume, lambda path: checked_checkpoint(path, cfg, recipe))
