"""Files: atomic writes, and the one envelope every torchfuzzy ``torch.save`` file wears.

An atomic write goes to a temporary file in the same directory, then ``os.replace``: an
interrupted or failing write leaves the previous file (or none) and no temporary behind.

JSON files are strict (:func:`write_json_atomic`): a float that is not finite is written as
``null`` with a ``"<key>_reason"`` beside it, never as the ``NaN``/``Infinity`` that strict readers
reject.

The envelope is a dict ``{"format": tag, "version": n, **payload}``, written by
:func:`save_envelope` and read by :func:`load_envelope`, which tells a damaged file, a foreign one
and one of another version apart, each with a ``ValueError`` that names the file.
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "atomic_write",
    "finite_json",
    "load_envelope",
    "save_atomic",
    "save_envelope",
    "write_json_atomic",
    "write_text_atomic",
]

# What torch.load raises on files that are not torch checkpoints (a missing file stays OSError).
_NOT_A_CHECKPOINT = (
    pickle.UnpicklingError,
    RuntimeError,
    EOFError,
    ValueError,
    TypeError,
    AttributeError,
    KeyError,
    IndexError,
    UnicodeDecodeError,
)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp_path)``, then move the temporary file onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write a UTF-8 text file atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _non_finite(value: Any) -> str | None:
    """What a non-finite float (or a list holding one) is, or ``None`` when it is JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return f"not a finite number ({value})"
    if isinstance(value, (list, tuple)) and any(_non_finite(v) for v in value):
        return "holds numbers that are not finite"
    return None


def finite_json(obj: Any) -> Any:
    """A copy of ``obj`` for strict JSON: each float that is not finite becomes ``None``.

    In a dict, a key whose value was (or held) such a float gains ``"<key>_reason"`` saying so,
    unless the dict already has one. Tuples become lists.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    if not isinstance(obj, Mapping):
        return obj
    out = {}
    for key, value in obj.items():
        out[key] = finite_json(value)
        reason = _non_finite(value)
        if reason is not None and f"{key}_reason" not in obj:
            out[f"{key}_reason"] = reason
    return out


def write_json_atomic(path: str | os.PathLike, obj: Any, *, indent: int = 2) -> Any:
    """Write ``finite_json(obj)`` as strict JSON, atomically; returns what was written."""
    clean = finite_json(obj)
    write_text_atomic(path, json.dumps(clean, indent=indent, allow_nan=False) + "\n")
    return clean


def save_atomic(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` atomically."""
    return atomic_write(path, lambda tmp: torch.save(obj, tmp))


def save_envelope(
    obj_dict: Mapping[str, Any],
    path: str | os.PathLike | io.BufferedIOBase,
    *,
    format: str,
    version: int,
) -> None:
    """``torch.save`` ``{"format": format, "version": version, **obj_dict}``.

    Args:
        obj_dict: the payload (tensors, numbers, strings, containers of them: what
            ``torch.load(weights_only=True)`` reads back); its keys must not be ``format`` or
            ``version``.
        path: a file path, written atomically, or a binary file object, written in place.
        format: the tag that :func:`load_envelope` checks.
        version: the layout version of the payload.

    Raises:
        ValueError: the payload uses a reserved key.
    """
    reserved = {"format", "version"} & set(obj_dict)
    if reserved:
        raise ValueError(f"the payload must not use the envelope's keys, got {sorted(reserved)}")
    envelope = {"format": format, "version": version, **obj_dict}
    if isinstance(path, (str, os.PathLike)):
        save_atomic(envelope, path)
    else:
        torch.save(envelope, path)


def load_envelope(
    path: str | os.PathLike | io.BufferedIOBase,
    *,
    format: str,
    version: int,
    what: str,
    hint: str | None = None,
    map_location: str | torch.device | None = None,
) -> dict:
    """Read a file written by :func:`save_envelope` with ``format`` and ``version``.

    Args:
        path: a file path or a binary file object.
        format, version: what the file must say it is.
        what: the kind of file, with its article, as the messages name it (``"a FractionalTSModel
            checkpoint"``).
        hint: how such a file is written (``"write one with model.save()"``), told when the
            file is not one.
        map_location: as in ``torch.load``.

    Returns:
        The whole envelope (``format`` and ``version`` included).

    Raises:
        ValueError: ``torch.load`` failed on it (a damaged, truncated or foreign file; the error
            is chained), it has no ``format`` tag, or it has another ``version``.
        FileNotFoundError, OSError: the file cannot be opened.
    """
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except _NOT_A_CHECKPOINT as err:
        raise ValueError(
            f"{path} is not {what}: torch.load raised {type(err).__name__} (a damaged, "
            "truncated or foreign file; see the chained exception)"
        ) from err
    if not isinstance(obj, dict) or obj.get("format") != format:
        raise ValueError(
            f"{path} is not {what} (no format tag {format!r})" + (f"; {hint}" if hint else "")
        )
    if obj.get("version") != version:
        raise ValueError(
            f"{path} has checkpoint format version {obj.get('version')!r}; this torchfuzzy "
            f"reads version {version}. Re-save it with a matching torchfuzzy."
        )
    return obj
