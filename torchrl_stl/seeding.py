"""Child seeds: one helper that derives every seed the library draws from a user's seed.

A user may pass any seed in ``[0, 2**64 - 1]`` (``torch.manual_seed``'s range). The seeds a recipe
derives from it (one per batch of episodes, per worker, per call, ...) must fit every consumer
(NumPy and ManiSkill take 32 bits) and must not collide: arithmetic such as ``seed * 100_003 + b``
overflows 32 (or 64) bits, and ``seed + 1000 * call + b`` gives ``--seed 0`` and ``--seed 1000`` the
same episodes. :func:`derive_seed` hashes the seed and the keys that name the child (an
unambiguous, length-prefixed encoding, BLAKE2b) into 32 bits instead.
"""

from __future__ import annotations

import hashlib
import operator

from .errors import OptionError

__all__ = ["derive_seed"]

MAX_SEED = 2**64 - 1
_PERSON = b"torchrl_stl.seed"  # BLAKE2b personalisation: these hashes are this library's seeds only


def _integer(value) -> int | None:
    """``value`` as a Python int (NumPy and torch integers too), or ``None`` (a bool is none)."""
    if isinstance(value, bool) or type(value).__name__ in ("bool", "bool_"):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None


def _word(value, what: str) -> bytes:
    """``value`` (an int or a str) as a tagged, length-prefixed byte string."""
    if isinstance(value, str):
        tag, body = b"s", value.encode("utf-8")
    else:
        n = _integer(value)
        if n is None:
            raise TypeError(f"{what} must be an int or a str, got {value!r} ({type(value).__name__})")
        tag, body = b"i", str(n).encode()
    return tag + len(body).to_bytes(8, "little") + body


def derive_seed(seed: int, *keys: int | str) -> int:
    """The child seed of ``seed`` named by ``keys``: in ``[0, 2**32 - 1]``, the same on every
    machine and in every process, and for distinct ``(seed, keys)`` distinct but for chance
    (a 32-bit hash: two given children coincide with probability ``2**-32``).

    Args:
        seed: the user's seed, an integer in ``[0, 2**64 - 1]``.
        keys: what the child is for, e.g. ``derive_seed(seed, "episodes", b0)`` for the batch of
            episodes that starts at ``b0``; ints and strs (``1`` and ``"1"`` are different keys).

    Returns:
        The child seed, a Python int in ``[0, 2**32 - 1]`` (fits NumPy, ManiSkill and torch).

    Raises:
        OptionError: ``seed`` is negative, above ``2**64 - 1``, a bool or not an integer (one line).
        TypeError: a key is neither an int nor a str (a bool is not an int here); NumPy and torch
            integers count as ints.

    Examples:
        >>> derive_seed(0, "episodes", 0) == derive_seed(0, "episodes", 0)
        True
        >>> derive_seed(0, 1, 0) != derive_seed(1000, 0, 0)  # seed + 1000 * call + b collides
        True
        >>> 0 <= derive_seed(2**63 - 1, "worker", 3) < 2**32
        True
    """
    n = _integer(seed)
    if n is None or not 0 <= n <= MAX_SEED:
        raise OptionError(f"seed {seed!r}: a seed must be an integer in [0, 2**64 - 1]")
    h = hashlib.blake2b(digest_size=4, person=_PERSON)
    h.update(_word(n, "seed"))
    for i, key in enumerate(keys):
        h.update(_word(key, f"key {i}"))
    return int.from_bytes(h.digest(), "little")
