"""Throughput on a device: ZoneEnv's batched steps, the plan latency, ManiSkill's simulator.

On a GPU machine (the default, ``--device cuda``) and, for the baseline beside it, on the CPU:

    python benchmarks/devices.py --json docs/results/speed/bench_devices_cuda.json
    python benchmarks/devices.py --device cpu --json docs/results/speed/bench_devices_cpu.json

Every number is the median of ``--repeats`` timed runs after a warm-up, with the device synchronised
before each clock read. ManiSkill runs its GPU simulator (``physx_cuda``, batches of envs) on CUDA and
its CPU one (one env) on the CPU; it is left out where the maniskill extra is not installed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_stl.devices import resolve_device  # noqa: E402
from torchrl_stl.errors import UserError  # noqa: E402


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_s(fn, device: torch.device, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        _sync(device)
        t = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def zone_env(device: torch.device, batches, steps: int, repeats: int) -> list[dict]:
    """Env steps/s of ``ZoneEnv([B])`` under random actions (``step_and_maybe_reset``, as a collector)."""
    from torchrl_stl.envs import ZoneEnv

    rows = []
    for B in batches:
        env = ZoneEnv([B], goal="random", max_steps=200, seed=0, device=device)
        actions = [torch.rand(B, 2, device=device) * 2 - 1 for _ in range(8)]
        state = {"td": env.reset()}

        def run():
            td = state["td"]
            for i in range(steps):
                td["action"] = actions[i % 8]
                _, td = env.step_and_maybe_reset(td)
            state["td"] = td

        s = _median_s(run, device, repeats)
        rows.append({"B": B, "steps": steps, "median_s": s, "env_steps_per_s": B * steps / s})
        print(f"ZoneEnv B={B:>6}: {B * steps / s:12,.0f} env steps/s", flush=True)
    return rows


def plan_latency(device: torch.device, settings, repeats: int) -> list[dict]:
    """Seconds per ``plan`` call on the shipped ZoneEnv dynamics (phi2, horizon 24)."""
    from torchrl_stl.assets import default_dynamics_path, default_skills_path
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules import SkillLibrary, VFSDynamics
    from torchrl_stl.modules.planners import make_planner
    from torchrl_stl.tasks import RoleSTLObjective, make_task

    skills = SkillLibrary.load(default_skills_path("zones"))
    dyn = VFSDynamics.load(default_dynamics_path("zones"), k=skills.k, names=skills.names).to(device)
    task = make_task("phi2", horizon=24, eps_reach=0.9, eps_avoid=0.2)
    rows = []
    for planner, candidates, B in settings:
        assign = torch.tensor([[0, 1, 2]]).expand(B, 3)
        p = make_planner(planner, VFSWorldModelEnv(dyn, device=device), RoleSTLObjective(task.formula, assign),
                         candidates=candidates, horizon=24, seed=0, batch=B, chunk_size=max(1, 200_000 // B))
        z0 = torch.rand(B, skills.k, device=device)
        s = _median_s(lambda: p.plan(z0), device, repeats)
        rows.append({"planner": planner, "candidates": candidates, "batch": B, "median_s": s,
                     "s_per_episode": s / B})
        print(f"plan {planner} {candidates} candidates, batch {B:>4}: {s * 1e3:9.1f} ms ({s / B * 1e3:.2f} ms / episode)",
              flush=True)
    return rows


def maniskill(device: torch.device, batches, steps: int, repeats: int, pixels: bool) -> list[dict]:
    """Env steps/s of ``ManiSkillZonesEnv`` (its GPU simulator on CUDA, batches of envs)."""
    try:
        from torchrl_stl.envs.maniskill import ManiSkillZonesEnv
    except ImportError:
        print("ManiSkill: the maniskill extra is not installed; skipped")
        return []
    rows = []
    for N in batches:
        kw = {"sim_backend": "physx_cuda"} if device.type == "cuda" else {}
        env = ManiSkillZonesEnv(N, pixels=pixels, image_size=64, **kw)
        try:
            state = {"td": env.reset()}
            action = torch.zeros(N, 2, device=env.device)

            def run():
                td = state["td"]
                for _ in range(steps):
                    td["action"] = action
                    td = env.step(td)["next"]
                state["td"] = td

            s = _median_s(run, device, repeats)
        finally:
            env.close()
        rows.append({"num_envs": N, "pixels": pixels, "steps": steps, "median_s": s, "env_steps_per_s": N * steps / s})
        print(f"ManiSkill {'pixels' if pixels else 'features'} N={N:>4}: {N * steps / s:10,.0f} env steps/s", flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda", help="cuda (default), cuda:N or cpu")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="small sizes only (a smoke run)")
    p.add_argument("--no-maniskill", action="store_true")
    p.add_argument("--json")
    args = p.parse_args(argv)
    try:
        device = resolve_device(args.device)
    except UserError as e:
        sys.stderr.write(f"devices.py: error: {e}\n")
        return 2
    torch.set_num_threads(1 if device.type == "cuda" else torch.get_num_threads())
    gpu = device.type == "cuda"
    quick = args.quick
    out = {"device": str(device), "device_name": torch.cuda.get_device_name(device) if gpu else "cpu",
           "torch": torch.__version__, "threads": torch.get_num_threads(), "repeats": args.repeats}
    out["zone_env"] = zone_env(device, [256] if quick else ([1024, 8192, 65536] if gpu else [1024, 8192]),
                               steps=20 if quick else 100, repeats=args.repeats)
    settings = [("cem", 4000, 1), ("cem", 4000, 100), ("rs", 10_000, 1)]
    out["plan"] = plan_latency(device, settings[:1] if quick else settings, repeats=args.repeats)
    if not args.no_maniskill:
        sizes = [1] if not gpu else ([4] if quick else [16, 64, 256])
        steps = 10 if quick else 50
        out["maniskill"] = (maniskill(device, sizes, steps, args.repeats, pixels=False)
                            + maniskill(device, sizes, steps, args.repeats, pixels=True))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
