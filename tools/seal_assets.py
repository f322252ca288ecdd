"""Records the SHA-256 of each artifact file (``*.pt``) of saved asset folders in their manifest.

Manifests written by the recipes carry ``"sha256"`` already (:func:`torchrl_stl.runs.write_manifest`);
this adds it to folders saved before they did, so that loading them checks their bytes
(:func:`torchrl_stl.files.check_sha256`). The manifest's other fields are kept as they are.

    python tools/seal_assets.py torchrl_stl/assets/*/* examples/pointmaze/skills
    python tools/seal_assets.py --check torchrl_stl/assets/*/*     # exit 1 where a digest is missing or stale
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_stl.files import sha256_of
from torchrl_stl.runs import atomic_write_json

ARTIFACTS = ("*.pt",)


def digests(folder: Path) -> dict[str, str]:
    """The SHA-256 of each artifact file in ``folder``, by file name."""
    files = sorted(p for pattern in ARTIFACTS for p in folder.glob(pattern) if p.is_file())
    return {p.name: sha256_of(p) for p in files}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", type=Path, help="asset folders (each with a manifest.json)")
    p.add_argument("--check", action="store_true", help="only check; exit 1 where a digest is missing or stale")
    args = p.parse_args(argv)
    stale = []
    for folder in args.folders:
        man_path = folder / "manifest.json"
        if not man_path.is_file():
            print(f"seal_assets: {folder}: no manifest.json", file=sys.stderr)
            return 2
        man = json.loads(man_path.read_text())
        now = digests(folder)
        if man.get("sha256") == now:
            continue
        if args.check:
            stale.append(str(folder))
            continue
        man["sha256"] = now
        atomic_write_json(man_path, man)
        print(f"sealed {folder}: {', '.join(now)}")
    if stale:
        print(f"seal_assets: missing or stale sha256 in {', '.join(stale)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
