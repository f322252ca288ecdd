"""Follows a config through ``evaluate()``: which layers of the package its calls visit, and how often
a call goes back up a layer (a library function calling into the recipes or the CLI, the setup layer
calling a recipe).

Layers, top down: ``cli`` -> ``recipes`` -> ``setup`` -> the library (everything else). A tiny
ZoneEnv evaluation runs under ``sys.setprofile``; every call between two functions of the package in
different files is a *stop*. Prints the stops, the upward ones, and how often each recipe module is
entered from another file. Runs on any checkout (``PYTHONPATH=<checkout>``), so an older commit can
be measured the same way:

    PYTHONPATH=. python experiments/probes/config_path.py --json docs/results/history/config_path.json
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path


def layer(module: str) -> int:
    parts = module.split(".")
    sub = parts[1] if len(parts) > 1 else ""
    return {"cli": 0, "recipes": 1, "setup": 2}.get(sub, 3)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    import torch

    import torchrl_stl
    from torchrl_stl.recipes import EvaluateConfig, evaluate

    torch.set_num_threads(1)
    root = str(Path(torchrl_stl.__file__).parent)
    stops, upward, recipe_entries, files = 0, collections.Counter(), collections.Counter(), set()

    def module_of(frame) -> str | None:
        f = frame.f_code.co_filename
        if not f.startswith(root):
            return None
        rel = Path(f).relative_to(Path(root).parent).with_suffix("")
        return ".".join(rel.parts[:-1] if rel.parts[-1] == "__init__" else rel.parts)

    def profile(frame, event, arg):
        nonlocal stops
        if event != "call":
            return
        callee = module_of(frame)
        caller = module_of(frame.f_back) if frame.f_back is not None else None
        if callee is None or caller is None or callee == caller:
            return
        stops += 1
        files.update((caller, callee))
        if layer(callee) < layer(caller):
            upward[f"{caller} -> {callee}"] += 1
        if layer(callee) == 1:  # a recipe module entered from another file (a recipe or a layer below)
            recipe_entries[callee] += 1

    cfg = EvaluateConfig(task="phi1", episodes=2, batch=2, horizon=4, tau=5, candidates=8, seed=0)
    sys.setprofile(profile)
    try:
        evaluate(cfg, progress=False)
    finally:
        sys.setprofile(None)
    out = {"stops": stops, "files": len(files), "upward_calls": sum(upward.values()),
           "upward": dict(upward.most_common()), "recipe_module_entries": sum(recipe_entries.values()),
           "recipe_modules_entered": dict(recipe_entries.most_common())}
    print(f"{stops} calls between files of the package, {len(files)} files; {sum(upward.values())} back up a layer")
    for edge, n in upward.most_common(10):
        print(f"  up x{n}: {edge}")
    for mod, n in recipe_entries.most_common(10):
        print(f"  {mod} entered from another file x{n}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
