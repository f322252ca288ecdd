"""Pixel skills that act on the median of several libraries' scene estimates
(``PixelSkillLibrary.with_members``): the first library's teacher, scene constants and hold, its own
estimate and each member's; the manifest records where the members came from.

    python experiments/probes/ensemble_pixel_skills.py runs/pixel_skills_ens \\
        torchrl_stl/assets/maniskill/pixel_skills runs/pixel_skills_2cam_scratch/skills

Two libraries give the mean of their estimates, three or more the coordinate-wise median. The env
renders every member's cameras (the ensemble's ``meta["env"]``). ``meta["ensemble_training_wall_s"]``
adds up what every member's distillation cost (a distillation budget counts them all).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out")
    p.add_argument("skills", nargs="+", help="pixel skills folders with scene heads; the first one acts")
    a = p.parse_args(argv)
    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary

    try:
        if len(a.skills) < 2:
            raise ValueError("an ensemble needs at least two pixel skills folders")
        libs = [PixelSkillLibrary.load(s) for s in a.skills]
        ens = libs[0].with_members(*libs[1:])
    except (OSError, ValueError) as err:
        print(f"error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    first = libs[0]
    manifest = {k: v for k, v in first.manifest.items() if k not in first.config() and k not in ("meta", "git_commit")}
    # what the ensemble cost to train: every member's distillation, with the runs each continued
    cost = sum(float(lib.manifest.get("training_wall_s", 0.0)) + float((lib.meta or {}).get("init", {}).get(
        "total_training_wall_s", 0.0)) for lib in libs)
    ens.meta = {**(ens.meta or {}), "ensemble_of": list(a.skills), "ensemble_training_wall_s": cost}
    ens.save(a.out, manifest=manifest)
    print(json.dumps({"out": a.out, "members": a.skills[1:], "inputs": ens.in_keys}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
