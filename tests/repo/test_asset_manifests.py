"""The shipped assets (torchrl_stl/assets/, examples/pointmaze/skills): each manifest's ``sha256``
(file name -> SHA-256, as the run folders' manifests write it) matches its files, checked with
hashlib independently of the library; and every artifact file is listed there."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MANIFESTS = sorted([*(ROOT / "torchrl_stl" / "assets").glob("*/*/manifest.json"),
                    ROOT / "examples" / "pointmaze" / "skills" / "manifest.json"])
ARTIFACT_SUFFIXES = (".pt",)


def _id(path: Path) -> str:
    return str(path.parent.relative_to(ROOT))


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def test_the_shipped_manifests_are_found():
    assert len(MANIFESTS) >= 13 and all(m.is_file() for m in MANIFESTS)


@pytest.mark.parametrize("manifest", MANIFESTS, ids=_id)
def test_recorded_sha256_matches_the_files(manifest):
    recorded = json.loads(manifest.read_text()).get("sha256", {})
    for name, digest in recorded.items():
        path = manifest.parent / name
        assert path.is_file(), f"{_id(manifest)}: sha256 lists {name}, which is not there"
        assert _sha256(path) == digest, f"{_id(manifest)}/{name}: the file differs from its manifest's sha256"


@pytest.mark.parametrize("manifest", MANIFESTS, ids=_id)
def test_every_artifact_is_listed_with_its_sha256(manifest):
    recorded = json.loads(manifest.read_text()).get("sha256", {})
    artifacts = sorted(p.name for p in manifest.parent.iterdir() if p.suffix in ARTIFACT_SUFFIXES)
    assert artifacts and all(name in recorded for name in artifacts), f"{_id(manifest)}: no sha256 for {artifacts}"
