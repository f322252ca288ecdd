"""Recipe: evaluate a VFS dynamics model on fresh episodes (``torchrl-stl evaluate-dynamics``).

Collects episodes the model never saw (with the skills and ``tau`` it was trained for) and scores
its one-step and open-loop predictions against the persistence and mean-change baselines
(:func:`~torchrl_stl.modules.dynamics_fit.evaluate_dynamics`); optionally keeps its one-step errors
on them beside it (the plans' success probabilities).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from tensordict import TensorDict

from ..envs.registry import contract_of
from ..modules.dynamics import VFSDynamics
from ..modules.dynamics_fit import MeanChangeBaseline, episodes_to_transitions, evaluate_dynamics, held_out_errors
from ..modules.errors_model import ERRORS_FILE, DynamicsErrors
from ..runs import write_manifest
from ..setup import load_dynamics, load_skills
from .collection import CollectConfig, collect, load_dataset

__all__ = ["evaluate_dynamics_on_fresh_episodes", "save_held_out_errors"]


def evaluate_dynamics_on_fresh_episodes(model: str | Path | None = None, *, env: str | None = None, data=None,
                                        episodes: int = 500, horizon: int = 24, seed: int = 987,
                                        skills: str | None = None, save_errors: bool = False):
    """``torchrl-stl evaluate-dynamics``: :func:`evaluate_dynamics` on freshly collected episodes.

    Args:
        model: the dynamics folder (``None``: the shipped asset of the skills' env).
        env: whose shipped assets to use (``None``: zones, or with ``skills`` their env; an error if
            ``skills`` were trained for another).
        data: a dataset folder whose episodes fit the mean-change baseline (``None``: as many more
            fresh episodes).
        episodes: fresh held-out episodes to collect and score (with the model's ``tau``).
        horizon: high-level steps per episode, and of the open-loop test.
        seed: the collection's seed.
        skills: the skill folder (``None``: the shipped asset).
        save_errors: also keep the model's one-step errors on the fresh episodes in its folder
            (:func:`save_held_out_errors`): they give its plans' success probabilities.

    Returns:
        ``(model, result)``: the loaded :class:`~torchrl_stl.modules.VFSDynamics` and the result of
        :func:`evaluate_dynamics`.

    Raises:
        DynamicsCheckpointError, FileNotFoundError, ValueError: a bad model or dataset.
    """
    lib = load_skills(skills, env=env)  # skills of another env than --env: an error
    model = load_dynamics(model, skills=lib)  # default: the shipped model of the skills' env, checked against them
    env = contract_of(lib, env).name
    data_tau = model.manifest.get("data", {}).get("tau")  # score on the tau the model was trained for
    if data:
        _, fit_eps, _ = load_dataset(data)
    with tempfile.TemporaryDirectory() as tmp:
        collect(CollectConfig(transitions=(episodes + (0 if data else episodes)) * horizon, horizon=horizon, seed=seed,
                              skills=skills, tau=data_tau, env=env), tmp, progress=False)
        _, fresh, _ = load_dataset(tmp)
    if not data:
        fit_eps, fresh = fresh[episodes:], fresh[:episodes]
    fit = MeanChangeBaseline(*episodes_to_transitions(fit_eps, model.k), model.n_actions)
    res = evaluate_dynamics(model, fresh[:episodes], baseline=fit, horizon=horizon)
    if save_errors:
        save_held_out_errors(model, fresh[:episodes], source=f"{episodes} fresh episodes of {horizon} options "
                                                              f"(evaluate-dynamics, seed {seed})")
    return model, res


def save_held_out_errors(model: VFSDynamics, eps: TensorDict, *, source: str) -> DynamicsErrors:
    """Measures ``model``'s one-step errors on the episodes ``eps`` (which it must not have been
    trained on) and writes them beside it (``errors.pt``; the manifest's ``"errors"`` says from
    what), leaving its weights as they are. Returns them."""
    errors = held_out_errors(model, eps)
    folder = Path(model.manifest_path).parent
    errors.save(folder)
    model.errors = errors
    manifest = json.loads(Path(model.manifest_path).read_text())
    manifest["errors"] = {"source": source, **errors.summary()}
    model.manifest = write_manifest(model.manifest_path, manifest, artifacts=["dynamics.pt", ERRORS_FILE])
    return errors
