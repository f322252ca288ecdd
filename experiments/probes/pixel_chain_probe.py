"""Where chained pixel pushes fail: the chains of ``skill_chains.py`` (same seed, same chains),
with every low-level step's true scene, the skills' scene estimate, the proprioception and the
action recorded, then three summaries:

* **failures by kind**: ``lost`` (the cube ends outside ``WORKSPACE``), ``false hold`` (the estimate
  put the cube ``hold_margin`` inside the goal disc while it was not, so the option held), ``stalled``
  (the gripper moved under 2 mm per step for 15 steps or more: the policy at a fixed point) and
  ``short`` (the rest: time ran out);
* **the estimate's errors** (cube and discs, planar, while the cube is inside ``WORKSPACE``);
* **which error moves the action**: the teacher's action on the true scene against its action when
  one part of the scene (cube position, height, yaw, velocity, discs) comes from the estimate.

    python experiments/probes/pixel_chain_probe.py --skills data/pixel_skills_one_camera --chains 60 \\
        --json docs/results/pixels/bench_pixel_chain_probe.json

``--members A B ...`` makes the skills an ensemble of scene estimates
(``PixelSkillLibrary.with_members``: the median of their own and A's, B's, ... estimates) and adds each
estimator's own errors on the same frames (``member_errors``: the skills' own first).
``--backoff M`` sets the skills' hold back-off (``PixelSkillLibrary.hold_action``); ``--disc-median``
replaces the disc estimates by their running median over the episode (the discs do not move; a
probe of temporal fusion, batch 1 only).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from torchrl_stl.envs.maniskill import SCENE_DIM, WORKSPACE, scene_of  # noqa: E402
from torchrl_stl.setup import load_skills, make_skill_env  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: skill_chains
from skill_chains import run_chains, with_scene_constants  # noqa: E402

PARTS = {"cube_xy": slice(0, 2), "cube_z": slice(2, 3), "yaw": slice(3, 5), "velocity": slice(5, 7),
         "discs": slice(SCENE_DIM, None)}


def with_disc_median(skills):
    """Patches ``skills._estimate`` (batch 1): the discs' estimate is the median of every frame's since
    :func:`clear`; returns ``clear``."""
    hist = {"frame": None, "discs": []}
    raw = skills._estimate

    def estimate(obs, maps=None):
        scene, proprio = raw(obs, maps)
        if hist["frame"] is None or not torch.equal(hist["frame"], obs["pixels"]):
            hist["frame"] = obs["pixels"].clone()
            hist["discs"].append(scene[0, SCENE_DIM:].clone())
        med = torch.stack(hist["discs"]).median(0).values
        return torch.cat([scene[:, :SCENE_DIM], med.expand(scene.shape[0], -1)], -1), proprio

    def clear():
        hist["frame"], hist["discs"] = None, []

    skills._estimate = estimate
    return clear


@torch.no_grad()
def trace(skills, n: int, length: int, seed: int, disc_median: bool = False) -> tuple[list, list]:
    """``(steps, pushes)``: a dict per low-level step and ``(chain, position, goal, reached)`` per push."""
    env = make_skill_env(skills, 1, seed=seed)
    senv = env.base_env
    clear = with_disc_median(skills) if disc_median else (lambda: None)
    steps, where = [], {}
    plain = senv._low_action

    def logged(low, goal, avoid, escape=None, held=None):
        obs = senv.skill_observation(low)
        est = skills.scene(obs)
        action = plain(low, goal, avoid, escape, held)
        own = [m._own_estimate(obs)[0][0] for m in (skills, *skills.members)] if len(skills.members) else []
        steps.append({"true": scene_of(low["observation"])[0], "est": est[0], "proprio": low["proprio"][0].float(),
                      "goal": int(goal[0].argmax()), "action": action[0], "own": own, **where})
        return action

    def before_push(chain, pos):
        if pos == 0:
            clear()
            print(f"chain {chain + 1}/{n}", file=sys.stderr, flush=True)
        where.update(chain=chain, pos=pos)

    senv._low_action = logged
    pushes = run_chains(env, skills.k, n, length, seed, before_push=before_push)
    env.env.close()
    return steps, pushes


def in_workspace(xy: torch.Tensor) -> torch.Tensor:
    x0, x1, y0, y1 = WORKSPACE
    return (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)


def failure_kind(skills, rows: list) -> str:
    true, est = torch.stack([r["true"] for r in rows]), torch.stack([r["est"] for r in rows])
    tcp = torch.stack([r["proprio"][:2] for r in rows])
    disc = SCENE_DIM + 2 * rows[0]["goal"]
    if not bool(in_workspace(true[-1, :2])):
        return "lost"
    seen = (est[:, :2] - est[:, disc:disc + 2]).norm(dim=-1) < skills.scene_constants["zone_radius"] - skills.hold_margin
    if bool(seen.any()):
        return "false hold"
    if int(((tcp[1:] - tcp[:-1]).norm(dim=-1) < 0.002).sum()) >= 15:
        return "stalled"
    return "short"


def quantiles(x: torch.Tensor) -> dict:
    return {f"p{int(q * 100)}_cm": round(float(x.quantile(q)) * 100, 2) for q in (0.5, 0.9, 0.99)}


@torch.no_grad()
def summarise(skills, steps: list, pushes: list, length: int) -> dict:
    n = len(pushes) // length
    by: dict = {}
    for r in steps:
        by.setdefault((r["chain"], r["pos"]), []).append(r)
    kinds = {pos: {} for pos in range(length)}
    for chain, pos, _, ok in pushes:
        if not ok:
            kind = failure_kind(skills, by[(chain, pos)])
            kinds[pos][kind] = kinds[pos].get(kind, 0) + 1
    true, est = torch.stack([r["true"] for r in steps]), torch.stack([r["est"] for r in steps])
    proprio = torch.stack([r["proprio"] for r in steps])
    goal = torch.eye(skills.k)[torch.tensor([r["goal"] for r in steps])]
    inside = in_workspace(true[:, :2])
    discs = (true[:, SCENE_DIM:] - est[:, SCENE_DIM:]).unflatten(-1, (skills.k, 2)).norm(dim=-1)

    def action(scene):
        return torch.tanh(skills.from_scene(scene, proprio, goal)["action"])

    reference = action(true)
    moved = {}
    for name, part in PARTS.items():
        mixed = true.clone()
        mixed[:, part] = est[:, part]
        d = (action(mixed) - reference).norm(dim=-1)
        moved[name] = {"mean": round(float(d.mean()), 3), "frac_over_0.5": round(float((d > 0.5).float().mean()), 3)}
    d = (action(est) - reference).norm(dim=-1)
    moved["all"] = {"mean": round(float(d.mean()), 3), "frac_over_0.5": round(float((d > 0.5).float().mean()), 3)}
    members = {}
    if steps and steps[0]["own"]:
        for i in range(len(steps[0]["own"])):
            e = torch.stack([r["own"][i] for r in steps])
            members[f"estimator_{i}"] = {
                "cube_error": quantiles((true[inside, :2] - e[inside, :2]).norm(dim=-1)),
                "disc_error": quantiles((true[:, SCENE_DIM:] - e[:, SCENE_DIM:]).unflatten(-1, (skills.k, 2))
                                        .norm(dim=-1)[inside].flatten())}
    return {"chains": n,
            "success": [sum(ok for _, p, _, ok in pushes if p == pos) / n for pos in range(length)],
            "failures": {f"skill_{pos + 1}": kinds[pos] for pos in range(length)},
            "cube_error": quantiles((true[inside, :2] - est[inside, :2]).norm(dim=-1)),
            "disc_error": quantiles(discs[inside].flatten()),
            "yaw_estimate_norm_p50": round(float(est[:, 3:5].norm(dim=-1).median()), 3),
            "action_moved_by": moved, **({"member_errors": members} if members else {})}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skills", default="torchrl_stl/assets/maniskill/pixel_skills")
    p.add_argument("--chains", type=int, default=60)
    p.add_argument("--length", type=int, default=3)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--backoff", type=float, help="the hold's back-off from the cube (m)")
    p.add_argument("--disc-median", action="store_true")
    p.add_argument("--members", nargs="+", default=[], help="pixel skills whose scene estimates join the skills' own")
    p.add_argument("--trace", help="save every step's record here (torch.save)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    skills = load_skills(a.skills, env="maniskill")
    if getattr(skills, "teacher", None) is None:
        print("pixel_chain_probe: needs pixel skills with a scene head", file=sys.stderr)
        return 2
    if a.members:
        skills = skills.with_members(*(load_skills(m, env="maniskill") for m in a.members))
    with_scene_constants(skills, backoff=a.backoff)
    steps, pushes = trace(skills, a.chains, a.length, a.seed, a.disc_median)
    if a.trace:
        torch.save({"steps": steps, "pushes": pushes}, a.trace)
    res = summarise(skills, steps, pushes, a.length) | {"seed": a.seed, "backoff": a.backoff,
                                                         "disc_median": a.disc_median, "skills": a.skills,
                                                         "members": a.members}
    print(json.dumps(res, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
