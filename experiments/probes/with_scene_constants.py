"""A copy of saved pixel skills with some scene constants changed (the hold, the edge guard, ...):
the learned weights and everything else as they were; the manifest records what changed.

    python experiments/probes/with_scene_constants.py torchrl_stl/assets/maniskill/pixel_skills \\
        runs/pixel_skills_2cam_hold backoff=0.08 hold_latch=true

Constants (``PixelSkillLibrary``'s ``scene``): ``backoff`` (m), ``hold_latch`` (true / false),
``edge_margin`` (m), ``yaw_samples`` (int), ``clearance`` and ``pass_radius`` (m).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

KINDS = {"backoff": float, "edge_margin": float, "clearance": float, "pass_radius": float,
         "yaw_samples": int, "hold_latch": lambda s: {"true": True, "false": False}[s.lower()]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src")
    p.add_argument("out")
    p.add_argument("set", nargs="+", metavar="NAME=VALUE")
    a = p.parse_args(argv)
    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary

    try:
        changes = {}
        for item in a.set:
            name, _, value = item.partition("=")
            if name not in KINDS:
                raise ValueError(f"unknown scene constant {name!r} (one of {', '.join(sorted(KINDS))})")
            try:
                changes[name] = KINDS[name](value)
            except (KeyError, ValueError):
                raise ValueError(f"{name}={value!r} is not a valid value") from None
        lib = PixelSkillLibrary.load(a.src)
        if lib.scene_constants is None:
            raise ValueError(f"{a.src}: these pixel skills have no scene head, so no scene constants")
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    lib.scene_constants.update(changes)
    # the training record carries over; the architecture, meta and commit are written afresh by save
    manifest = {k: v for k, v in lib.manifest.items() if k not in lib.config() and k not in ("meta", "git_commit")}
    lib.meta = {**(lib.meta or {}), "scene_constants_from": {"skills": a.src, "changed": changes}}
    lib.save(a.out, manifest=manifest)
    print(json.dumps({"out": a.out, "scene": lib.scene_constants}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
