"""Reading the library's own files (manifests, ``.pt`` checkpoints) with one-line errors.

A truncated, corrupt or foreign file raises the caller's :class:`~torchrl_stl.errors.UserError`
subclass with a message that names the file and what is wrong with it, never a traceback from
``json`` or ``torch``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from .errors import UserError, one_line

__all__ = ["read_json_object", "load_torch_file", "sha256_of", "check_sha256"]


def read_json_object(path: str | Path, error: type[UserError] = UserError, *, what: str = "manifest",
                     label: str | None = None) -> dict:
    """The JSON object in ``path``.

    Args:
        path: the file.
        error: the exception class raised.
        what: what the file should be (in the messages: "not a {what}").
        label: how the messages name the file (default: its path; e.g. ``"--config PATH"``).

    Raises:
        error: the file cannot be read, is not valid JSON (or not UTF-8), or holds no JSON object.
    """
    p = Path(path)
    name = one_line(label if label is not None else p)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise error(f"{name}: not a {what} (not UTF-8 text)") from None
    except json.JSONDecodeError as e:
        raise error(f"{name}: not valid JSON ({e}); the {what} is corrupt") from None
    except OSError as e:
        raise error(f"{name}: cannot read the {what} ({one_line(e.strerror or e)})") from None
    if not isinstance(data, dict):
        raise error(f"{name}: not a {what} (expected a JSON object, got {type(data).__name__})")
    return data


def load_torch_file(path: str | Path, error: type[UserError] = UserError, *, what: str = "checkpoint",
                    keys=(), weights_only: bool = True, map_location="cpu") -> dict:
    """``torch.load(path)``: a dict with the ``keys`` given.

    Raises:
        error: the file cannot be read (truncated, corrupt, not a torch file), is not a dict, or lacks
            one of ``keys``.
    """
    import torch  # only here: the CLI's light commands need no torch

    p = Path(path)
    try:
        data = torch.load(p, map_location=map_location, weights_only=weights_only)
    except OSError as e:
        raise error(f"{one_line(p)}: cannot read the {what} ({one_line(e.strerror or e)})") from None
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        detail = "truncated or corrupt" if "zip" in str(e).lower() or isinstance(e, EOFError) else type(e).__name__
        raise error(f"{one_line(p)}: not a readable {what} ({detail}); replace or remove it") from None
    if not isinstance(data, dict) or any(k not in data for k in keys):
        missing = [k for k in keys if not isinstance(data, dict) or k not in data]
        raise error(f"{one_line(p)}: not a {what} (missing {', '.join(map(repr, missing)) or 'its fields'})")
    return data


def sha256_of(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, as hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_sha256(folder: str | Path, manifest: dict, error: type[UserError] = UserError) -> None:
    """Checks the files a manifest lists under ``"sha256"`` (file name -> SHA-256 hex, as
    :func:`torchrl_stl.runs.write_manifest` writes it) against their bytes. A manifest without
    ``"sha256"`` (an asset saved before manifests carried it) is not checked.

    A listed file that is not there is left to its loader (a required one is refused there, an
    optional one such as a dynamics model's ``errors.pt`` may have been removed on purpose).

    Raises:
        error: a listed file's bytes differ from the recorded SHA-256 (the message names the file:
            it was changed after it was saved, or is corrupt).
    """
    recorded = manifest.get("sha256") or {}
    if not isinstance(recorded, dict):
        raise error(f"{one_line(Path(folder) / 'manifest.json')}: its sha256 is not a mapping of file names to digests")
    for name, digest in recorded.items():
        path = Path(folder) / str(name)
        if path.is_file() and sha256_of(path) != digest:  # (an optional file removed: its loader decides)
            raise error(f"{one_line(path)}: its bytes differ from the SHA-256 its manifest records (changed "
                        f"after it was saved, or corrupt); restore the file or save the asset again")
