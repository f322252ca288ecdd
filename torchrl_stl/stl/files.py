"""Reading a ``[T, k]`` signal from a file: a CSV with a header of channel names, or a ``.npy``."""

from __future__ import annotations

import csv
import io
import math
import stat
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..errors import SignalFileError, one_line
from .parser import check_channel_names

__all__ = ["load_signal"]


def load_signal(path: str, signals: Sequence[str] | None):
    """Reads a ``[T, k]`` signal from a CSV with a header of channel names, or a ``.npy``.

    CSV: UTF-8 text (a byte-order mark is accepted), a header row of distinct channel names, then
    one row of numbers per sample; blank lines are skipped. ``.npy``: a numeric ``[T, k]`` array
    (loaded with ``allow_pickle=False``); its channels are named by ``signals``.

    Args:
        path: the file.
        signals: channel names in signal order; for a CSV they pick (and order) its columns.

    Returns:
        ``(z, names)``: the ``[T, k]`` float64 tensor and its channel names.

    Raises:
        SignalFileError: one line naming the file and what is wrong with it (missing, a directory, not
            UTF-8 or binary, empty, duplicate or missing columns, a non-numeric or non-finite
            cell, a pickled or wrongly shaped ``.npy``).
    """
    p, name = Path(path), one_line(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise SignalFileError(f"signal file not found: {name}") from None
    except OSError as e:
        raise SignalFileError(f"{name}: cannot read ({one_line(e.strerror or e)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise SignalFileError(f"{name}: is a directory, not a signal file (a CSV or a .npy)")
    if not stat.S_ISREG(st.st_mode):
        raise SignalFileError(f"{name}: not a regular file")
    if p.suffix.lower() == ".npy":
        try:
            with p.open("rb") as fh:
                magic = fh.read(6)
        except OSError as e:
            raise SignalFileError(f"{name}: cannot read ({one_line(e.strerror or e)})") from None
        if magic[:4] == b"PK\x03\x04":
            raise SignalFileError(f"{name}: an .npz archive, not a .npy array")
        if magic != b"\x93NUMPY":
            raise SignalFileError(f"{name}: not a .npy file (no NumPy header); expected a numeric [T, k] array")
        try:
            arr = np.load(p, allow_pickle=False)
        except ValueError as e:
            if "pickle" in str(e):
                raise SignalFileError(f"{name}: the .npy holds pickled Python objects, which are not loaded; "
                                "save a numeric array") from None
            raise SignalFileError(f"{name}: not a readable .npy array ({one_line(e)})") from None
        except (OSError, EOFError) as e:
            raise SignalFileError(f"{name}: not a readable .npy array ({one_line(e)})") from None
        if arr.dtype.kind not in "biuf":
            raise SignalFileError(f"{name}: holds {arr.dtype} values, expected numbers")
        if arr.ndim != 2:
            raise SignalFileError(f"{name}: expected a [T, k] array (time, channels), got shape {arr.shape}")
        if arr.shape[0] == 0 or arr.shape[1] == 0:
            raise SignalFileError(f"{name}: empty array (shape {arr.shape})")
        if signals is None:
            raise SignalFileError(f"{name}: a .npy signal has no channel names; pass --signals a,b,...")
        if arr.shape[1] != len(signals):
            raise SignalFileError(f"{name}: {arr.shape[1]} columns but {len(signals)} --signals given")
        return torch.as_tensor(arr.astype(np.float64)), tuple(signals)
    return _load_csv(p, name, signals)


def _load_csv(p: Path, name: str, signals: Sequence[str] | None):
    try:
        data = p.read_bytes()
    except OSError as e:
        raise SignalFileError(f"{name}: cannot read ({one_line(e.strerror or e)})") from None
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise SignalFileError(f"{name}: UTF-16 text; save the CSV as UTF-8")
    if b"\x00" in data:
        raise SignalFileError(f"{name}: a binary file, expected a CSV (UTF-8 text with a header of channel names) or a .npy")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise SignalFileError(f"{name}: not UTF-8 text (bad byte at offset {e.start}); expected a CSV with a header "
                        "of channel names, or a .npy") from None
    rows: list[tuple[int, list[str]]] = []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        for cells in reader:
            cells = [c.strip() for c in cells]
            if any(cells):
                rows.append((reader.line_num, cells))
    except csv.Error as e:
        raise SignalFileError(f"{name}: line {reader.line_num}: not valid CSV ({one_line(e)})") from None
    if not rows:
        raise SignalFileError(f"{name}: empty file (expected a header of channel names, then one row per sample)")
    header = rows[0][1]
    for i, h in enumerate(header):
        if not h:
            raise SignalFileError(f"{name}: header column {i + 1} has no name")
    dups = sorted({h for h in header if header.count(h) > 1})
    if dups:
        raise SignalFileError(f"{name}: duplicate column names in the header: {', '.join(dups)}")
    if signals is None:
        try:
            check_channel_names(header)
        except ValueError as e:
            raise SignalFileError(f"{name}: the header row must name the channels: {e}") from None
    if len(rows) == 1:
        raise SignalFileError(f"{name}: no data rows under the header")
    values = []
    for line, cells in rows[1:]:
        if len(cells) != len(header):
            raise SignalFileError(f"{name}: line {line} has {len(cells)} values, the header has {len(header)} "
                            f"({', '.join(header)})")
        row = []
        for col, cell in zip(header, cells):
            try:
                v = float(cell)
            except ValueError:
                raise SignalFileError(f"{name}: line {line}, column {col}: {one_line(repr(cell))} is not a number") from None
            if not math.isfinite(v):
                raise SignalFileError(f"{name}: line {line}, column {col}: {cell!r} is not a finite number "
                                "(NaN and inf cannot be scored)")
            row.append(v)
        values.append(row)
    z = torch.tensor(values, dtype=torch.float64)
    if signals is not None:
        missing = [s for s in signals if s not in header]
        if missing:
            raise SignalFileError(f"{name}: no column for the channels {', '.join(missing)} (header: {', '.join(header)})")
        return z[:, [header.index(s) for s in signals]], tuple(signals)
    return z, tuple(header)
