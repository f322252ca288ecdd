"""The PPO pieces of the skill training recipes (TorchRL's ``ClipPPOLoss`` and ``GAE``): the settings
check before any work (:func:`check_ppo_settings`), the loss and advantage modules (:func:`ppo_loss`),
the epochs of minibatch updates over a batch (:func:`ppo_epochs`), a batch's training numbers
(:func:`batch_row`) and what happens after each batch (:class:`PPOSchedule`: evaluations, early
stop, logs, checkpoints). ``cfg`` is a recipe's config (``SkillTrainConfig``, ``LTL2ActionConfig``).
"""

from __future__ import annotations

import torch
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from ..errors import OptionError
from ..progress import progress_bar

__all__ = ["check_ppo_settings", "ppo_loss", "anneal_lr", "ppo_epochs", "batch_row", "PPOSchedule"]


def _count(name: str, value, low: int, what: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise OptionError(f"{name} must be an integer >= {low}{what}, got {value!r}")


def check_ppo_settings(cfg, *, checkpoint_unit: str = "batches") -> None:
    """Refuses, in one line and before any work, PPO settings no run can train with: a minibatch
    larger than a batch (``num_envs * rollout``: no update would run), no epoch, or
    ``checkpoint_every`` / ``eval_every`` out of range (``checkpoint_every = 0`` divided by zero
    after the first batch). :func:`~torchrl_stl.recipes.skill_training.train_skills` and
    :func:`~torchrl_stl.recipes.train_ltl2action.train_ltl2action` call it.

    Args:
        cfg: a config with ``num_envs``, ``rollout``, ``minibatch``, ``epochs``, ``checkpoint_every``
            and ``eval_every`` (``SkillTrainConfig``, ``LTL2ActionConfig``).
        checkpoint_unit: what ``checkpoint_every`` counts, for the message.

    Raises:
        OptionError: the first setting out of range.
    """
    for name in ("num_envs", "rollout", "epochs", "minibatch"):
        _count(name, getattr(cfg, name), 1)
    _count("checkpoint_every", cfg.checkpoint_every, 1, f" ({checkpoint_unit} between checkpoints)")
    _count("eval_every", cfg.eval_every, 0, " (0: evaluate only at the end)")
    frames = cfg.num_envs * cfg.rollout
    if cfg.minibatch > frames:
        raise OptionError(f"minibatch = {cfg.minibatch} is larger than a batch (num_envs * rollout = {cfg.num_envs} * "
                          f"{cfg.rollout} = {frames} frames), so no PPO update would run; use minibatch <= {frames} "
                          f"or more num_envs / rollout")


def ppo_loss(cfg, actor, critic):
    """``(gae, loss)``: TorchRL's ``GAE`` (``cfg.gamma``, ``cfg.lmbda``) over ``critic`` and its
    ``ClipPPOLoss`` of ``actor`` and ``critic`` (``cfg.clip``, ``cfg.entropy``, ``cfg.critic_coeff``;
    an L2 critic loss, normalised advantages)."""
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=critic, average_gae=False)
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                          critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    return gae, loss_fn


def anneal_lr(optim, cfg, batch: int, n_batches: int) -> None:
    """Sets the learning rate of every group of ``optim`` to ``cfg.lr`` annealed linearly to zero over
    ``n_batches`` (at ``batch`` done), where ``cfg.anneal_lr``."""
    if cfg.anneal_lr:
        for group in optim.param_groups:
            group["lr"] = cfg.lr * (1 - batch / n_batches)


def ppo_epochs(flat, loss_fn, optim, params, cfg):
    """``cfg.epochs`` passes of clipped PPO over a flat batch in shuffled minibatches; the mean losses."""
    params = list(params)
    stats = []
    for _ in range(cfg.epochs):
        perm = torch.randperm(flat.shape[0])
        for i in range(0, flat.shape[0] - cfg.minibatch + 1, cfg.minibatch):
            losses = loss_fn(flat[perm[i : i + cfg.minibatch]])
            total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            optim.step()
            stats.append(losses.detach())
    return torch.stack(stats).mean()


def batch_row(data, stats) -> dict:
    """A batch's training numbers: the fraction of its ended episodes that reached (biased high
    early on), how many ended, and the mean losses."""
    ended = int(data["next", "done"].sum())
    reached = float((data["next", "terminated"] & (data["next", "reward"] > 0)).sum())
    return {"train_success": reached / max(ended, 1), "episodes_ended": ended,
            "loss_objective": float(stats["loss_objective"]), "loss_critic": float(stats["loss_critic"]),
            "entropy": float(stats.get("entropy", torch.tensor(0.0)))}


class PPOSchedule:
    """What happens after each PPO batch of a skill training run: its row of training numbers, the
    evaluations (with early stop), the log, the progress bar and the checkpoints.

    Args:
        cfg: the run's config (``eval_every``, ``checkpoint_every``).
        run: the run folder's checkpointed pieces (:class:`~torchrl_stl.recipes.training.SkillTrainingRun`),
            resumed; its clock starts here.
        n_batches: the batches the run trains to.
        progress: show a progress bar.
    """

    def __init__(self, cfg, run, n_batches: int, *, progress: bool):
        self.cfg, self.run, self.state, self.n_batches = cfg, run, run.state, n_batches
        self.bar = progress_bar(total=n_batches, initial=self.state["batch"], desc="skills", unit="batch",
                                disable=not progress, dynamic_ncols=True)
        run.start_clock()

    def batch_done(self, data, stats) -> bool:
        """Counts the batch ``data`` (its PPO losses ``stats``); evaluates, logs and checkpoints where
        due. Returns whether the run is over (the budget reached or stopped early)."""
        cfg, run, state = self.cfg, self.run, self.state
        state["batch"] += 1
        state["frames"] += data.numel()
        row = {"batch": state["batch"], "frames": state["frames"], "wall_s": run.tick(), **batch_row(data, stats)}
        final = state["batch"] == self.n_batches
        if (cfg.eval_every and state["batch"] % cfg.eval_every == 0) or final:
            previous = run.last_eval()
            row.update(run.evaluate(10_000 + state["batch"]))
            stop = run.early_stop(previous, row)
            if stop:
                state["stopped"], final = stop, True
        state["history"].append(row)
        run.log(row, state["frames"])
        self.bar.set_postfix(train_sr=f"{row['train_success']:.2f}",
                             eval_min=f"{run.last_eval().get('eval_success_min', float('nan')):.2f}",
                             fps=f"{state['frames'] / max(state['wall_s'], 1e-9):.0f}")
        self.bar.update(1)
        if final:
            state["stopped"] = state.get("stopped") or run.budget_reached()
        if state["batch"] % cfg.checkpoint_every == 0 or final:
            run.save(state.get("stopped") or "in progress", frames=state["frames"], batches=state["batch"])
        return final

    def close(self) -> None:
        self.bar.close()

    @staticmethod
    def finalise(run) -> dict:
        """Evaluates and saves a resumed ``run`` with nothing left to train (e.g. resumed with a
        smaller budget); its final metrics."""
        state = run.state
        metrics = run.evaluate(10_000 + state["batch"])
        state["stopped"] = state.get("stopped") or run.budget_reached()
        run.save(state["stopped"], metrics=metrics, frames=state["frames"], batches=state["batch"])
        return {**metrics, "frames": state["frames"], "wall_s": state["wall_s"]}
