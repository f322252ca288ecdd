"""How well a pixel scene head learns where the cube and the discs are, offline, on a distillation
run's recorded chunks (issue 14): which encoder generalises to layouts it has not seen.

    python experiments/probes/pixel_scene_probe.py --data runs/pixel_skills_v3b/data --encoder keypoints \
        --train-chunks 14 --test-chunks 4 --updates 1600 --json docs/results/pixels/bench_pixel_scene_probe.json

Trains a fresh scene-head :class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary` (the shipped
state-based teacher frozen inside it) with the recipe's own loss (``dagger.distill_update``, the
settings of ``configs/maniskill_pixels.json``) on the first ``--train-chunks`` chunks, and reports
every ``--every`` updates the median planar errors of the estimated cube and disc centres on the next
``--test-chunks`` chunks (other layouts: every chunk draws its own) and on the training frames; at the
end the cube error split by how much of the cube the image shows (magenta pixels).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")


def _chunks(folder: Path, first: int, count: int):
    from tensordict import TensorDict

    return torch.cat([TensorDict.load_memmap(str(folder / f"c{c:05d}")).to_tensordict()
                      for c in range(first, first + count)])


def _cube_pixels(pixels: torch.Tensor) -> torch.Tensor:
    """How many pixels of each image are the cube's magenta."""
    p = pixels.float()
    return ((p[..., 0] > 140) & (p[..., 2] > 140) & (p[..., 1] < 90)).flatten(1).sum(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a distill-pixels run's data/ folder")
    ap.add_argument("--encoder", choices=["conv", "keypoints"], default="keypoints")
    ap.add_argument("--train-chunks", type=int, default=14)
    ap.add_argument("--test-chunks", type=int, default=4)
    ap.add_argument("--updates", type=int, default=1600)
    ap.add_argument("--every", type=int, default=400)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--keypoint-weight", type=float, help="the heat-map loss's weight (default: the config's)")
    ap.add_argument("--json")
    args = ap.parse_args()
    torch.set_num_threads(2)

    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv
    from torchrl_stl.envs.maniskill.dagger import agreement, distill_update
    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary
    from torchrl_stl.recipes.distill_pixels import load_distill_config
    from torchrl_stl.setup import load_skills

    folder = Path(args.data)
    train = _chunks(folder, 0, args.train_chunks)
    test = _chunks(folder, args.train_chunks, args.test_chunks)[::4]
    cfg = load_distill_config("configs/maniskill_pixels.json", keypoint_weight=args.keypoint_weight)
    teacher = load_skills(env="maniskill")
    torch.manual_seed(0)
    kw = dict(image_size=int(train["pixels"].shape[-2]), action_dim=teacher.action_dim, teacher=teacher,
              scene={"clearance": ManiSkillZonesEnv.detour_clearance, "pass_radius": ManiSkillZonesEnv.detour_pass})
    if args.encoder == "conv":
        student = PixelSkillLibrary(teacher.names, coords=True, **kw)
    else:
        student = PixelSkillLibrary(teacher.names, encoder="keypoints", channels=(16, 32, 32), hidden=(128, 128), **kw)
    opt = torch.optim.Adam([p for p in student.parameters() if p.requires_grad], lr=args.lr)
    gen = torch.Generator().manual_seed(0)
    rows, t0 = [], time.perf_counter()
    for u in range(1, args.updates + 1):
        distill_update(student, opt, train[torch.randint(0, train.shape[0], (cfg.batch,), generator=gen)], cfg)
        if u % args.every == 0 or u == args.updates:
            te, tr = agreement(student, test), agreement(student, train[::14])
            rows.append({"updates": u, "wall_s": time.perf_counter() - t0, "test": te,
                         "train_cube_err_cm": tr["cube_err_cm"], "train_disc_err_cm": tr["disc_err_cm"]})
            print(f"{u} updates ({rows[-1]['wall_s']:.0f} s): held-out cube {te['cube_err_cm']:.2f} cm, "
                  f"discs {te['disc_err_cm']:.2f} cm, agreement {te['agreement']:.2f}; training frames cube "
                  f"{tr['cube_err_cm']:.2f} cm, discs {tr['disc_err_cm']:.2f} cm", flush=True)
    seen = _cube_pixels(test["pixels"])
    with torch.no_grad():
        est = torch.cat([student.scene(part.select("pixels", "proprio")) for part in test.split(256)])
    err = (est[:, :2] - test["observation"][:, 3:5]).norm(dim=-1) * 100
    split = {}
    for lo, hi in ((0, 2), (2, 8), (8, 10_000)):
        sel = (seen >= lo) & (seen < hi)
        split[f"{lo}-{hi}"] = {"frames": int(sel.sum()), "cube_err_cm": float(err[sel].median())}
        print(f"cube pixels [{lo}, {hi}): {int(sel.sum())} frames, median cube error {float(err[sel].median()):.2f} cm")
    if args.json:
        Path(args.json).write_text(json.dumps({"encoder": args.encoder, "data": str(folder), "lr": args.lr,
                                               "keypoint_weight": cfg.keypoint_weight,
                                               "train_frames": train.shape[0], "test_frames": test.shape[0],
                                               "curve": rows, "cube_error_by_visibility": split}, indent=2) + "\n")


if __name__ == "__main__":
    main()
