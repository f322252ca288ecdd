"""A baseline policy's folder: ``policy.pt`` (the weights and the ``meta`` its networks are built
from) and ``manifest.json`` (how it was made, with the SHA-256 of ``policy.pt``, checked on load).

LTL2Action and DeepLTL store their policies the same way; each names its networks' builder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import torch

from ..files import check_sha256, read_json_object
from ..runs import atomic_save, write_manifest

__all__ = ["POLICY_FILE", "MANIFEST_FILE", "save_policy", "load_policy"]

POLICY_FILE, MANIFEST_FILE = "policy.pt", "manifest.json"


def save_policy(folder: str | Path, actor_value, meta: dict, manifest: dict) -> Path:
    """Writes ``policy.pt`` (weights and ``meta``) and ``manifest.json`` into ``folder``, atomically."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_save({"state_dict": actor_value.state_dict(), "meta": meta}, folder / POLICY_FILE)
    write_manifest(folder / MANIFEST_FILE, {**manifest, "meta": meta}, artifacts=[POLICY_FILE], default=None)
    return folder


def load_policy(folder: str | Path, build: Callable[[dict], torch.nn.Module], *, run_subfolder: str,
                name: str) -> tuple[torch.nn.Module, dict, dict]:
    """The networks (in eval mode), ``meta`` and manifest of a policy folder written by
    :func:`save_policy`, or of a run folder holding it in ``run_subfolder``.

    Args:
        folder: the policy folder, or a run folder.
        build: makes the networks from ``meta`` (their weights are then loaded).
        run_subfolder: where a run folder keeps its policy (``"ltl2action"``, ``"deepltl"``).
        name: the policy's kind in the messages (``"an LTL2Action"``).

    Raises:
        ValueError: one line: no policy there, a file that does not match the networks, or one
            whose bytes differ from its manifest's SHA-256.
    """
    folder = Path(folder)
    if (folder / run_subfolder / POLICY_FILE).exists() and not (folder / POLICY_FILE).exists():
        folder = folder / run_subfolder
    path = folder / POLICY_FILE
    if not path.is_file():
        raise ValueError(f"{folder}: no {name.split(' ', 1)[1]} policy ({POLICY_FILE} missing)")
    man_path = folder / MANIFEST_FILE
    manifest = read_json_object(man_path, ValueError, what="policy manifest") if man_path.is_file() else {}
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        av = build(ck["meta"])
        av.load_state_dict(ck["state_dict"])
    except Exception as e:  # a corrupt or foreign file: one line
        raise ValueError(f"{path}: not {name} policy of this version ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    check_sha256(folder, manifest, ValueError)  # a readable file, but not the one saved
    av.eval()
    return av, ck["meta"], manifest
