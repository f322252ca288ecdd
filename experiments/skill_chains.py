"""Skills run one after another, as a plan executes them: the success of the 1st, 2nd and 3rd skill
of random chains of distinct goals in a SkillEnv (ManiSkill: tau 50, the cube held once in its disc).

    python experiments/skill_chains.py --skills torchrl_stl/assets/maniskill/skills --chains 100 \\
        --json docs/results/skills/bench_skill_chains_maniskill.json

``--scene-noise S`` (ManiSkill state-based skills): the skills act on the scene as a perception
estimate would give it, the cube's and the discs' positions off by Gaussian errors of std ``S``
metres per axis that last (redrawn with probability ``--noise-switch`` per step), as the pixel
skills' teacher acts on their estimate; success is judged on the true scene.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchrl_stl.recipes.skill_evaluation import wilson_interval  # noqa: E402
from torchrl_stl.setup import load_skills, make_skill_env  # noqa: E402


class SeenThroughNoise:
    """A state-based ManiSkill library whose actions come from a noisy view of the scene
    (:func:`~torchrl_stl.envs.maniskill.with_scene_error`); everything else is the library's."""

    def __init__(self, lib, sigma: float, switch: float, seed: int):
        self.lib, self.sigma, self.switch = lib, float(sigma), float(switch)
        self.gen, self.error = torch.Generator().manual_seed(seed), None

    def __getattr__(self, name):
        return getattr(self.lib, name)

    def act(self, obs, skill, avoid=None, **kw):
        from torchrl_stl.envs.maniskill import scene_noise, with_scene_error

        f = obs if isinstance(obs, torch.Tensor) else obs["observation"]
        if self.error is None or float(torch.rand((), generator=self.gen)) < self.switch:
            self.error = scene_noise(f.shape[:-1], self.sigma, self.lib.k, self.gen)
        return self.lib.act(with_scene_error(f, self.error), skill, avoid, **kw)


@torch.no_grad()
def run_chains(env, k: int, n: int, length: int, seed: int, *, before_push=None) -> list[tuple[int, int, int, bool]]:
    """``(chain, position, goal, reached)`` for each push of ``n`` random chains of ``length`` distinct
    goals (drawn from ``seed``) in the SkillEnv ``env``; ``before_push(chain, position)`` is called
    before each push (the probes' hook)."""
    g = torch.Generator().manual_seed(seed)
    pushes = []
    for chain in range(n):
        td = env.reset()
        for pos, s in enumerate(torch.randperm(k, generator=g)[:length]):
            if before_push is not None:
                before_push(chain, pos)
            td["action"] = torch.nn.functional.one_hot(s, k)[None]
            td = env.step(td)["next"]
            pushes.append((chain, pos, int(s), bool(td["low_level", "inside"][0, :, s].any())))
    return pushes


def with_scene_constants(skills, **constants):
    """Pixel skills with the given scene constants (``None``: left as they are)."""
    for name, value in constants.items():
        if value is not None:
            skills.scene_constants[name] = value
    return skills


def chains(skills, n: int, length: int, seed: int, tau: int | None) -> dict:
    env = make_skill_env(skills, 1, seed=seed, tau=tau)
    hits = torch.zeros(length)
    for _, pos, _, reached in run_chains(env, skills.k, n, length, seed):
        hits[pos] += float(reached)
    env.env.close()
    return {f"skill_{i + 1}": {"success_rate": float(hits[i]) / n, "ci95": list(wilson_interval(int(hits[i]), n))}
            for i in range(length)} | {"chains": n, "tau": env.tau, "on_reach": env.on_reach, "seed": seed}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--skills")
    p.add_argument("--env", default="maniskill", choices=["zones", "maniskill"])
    p.add_argument("--chains", type=int, default=100)
    p.add_argument("--length", type=int, default=3)
    p.add_argument("--tau", type=int)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--scene-noise", type=float, default=0.0, help="see the module docstring (metres)")
    p.add_argument("--teacher", help="pixel skills: act through this state-based library instead of their own "
                                     "teacher (PixelSkillLibrary.with_teacher)")
    p.add_argument("--noise-switch", type=float, default=0.05)
    p.add_argument("--backoff", type=float, help="pixel skills: back the gripper this far (m) off the cube while "
                                                 "holding at a goal (the scene constant 'backoff')")
    p.add_argument("--yaw-samples", type=int, help="pixel skills: act on the teacher's action averaged over this "
                                                   "many cube yaws (the scene constant 'yaw_samples')")
    p.add_argument("--json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    skills = load_skills(a.skills, env=a.env)
    if a.teacher:
        skills = skills.with_teacher(load_skills(a.teacher, env=a.env))
    if a.backoff is not None or a.yaw_samples is not None:
        with_scene_constants(skills, backoff=a.backoff, yaw_samples=a.yaw_samples)
    if a.scene_noise:
        skills = SeenThroughNoise(skills, a.scene_noise, a.noise_switch, a.seed)
    res = chains(skills, a.chains, a.length, a.seed, a.tau)
    res.update(scene_noise=a.scene_noise, noise_switch=a.noise_switch, skills=a.skills, teacher=a.teacher,
               backoff=a.backoff, yaw_samples=a.yaw_samples)
    print(json.dumps(res, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
