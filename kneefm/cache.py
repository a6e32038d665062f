"""Disk cache keyed by content hash, written atomically.

A cache entry is one ``.npz`` file named by the SHA-256 of its inputs and parameters. It is
written to a temporary file in the same directory and renamed into place, so a reader sees
either nothing or a complete file. A file that still fails to load (a disk error, a foreign
file) is reported with a warning, deleted and recomputed: never read back as a result.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

log = logging.getLogger(__name__)


def content_hash(*parts: Any) -> str:
    """SHA-256 (hex, 20 chars) of arrays, strings, numbers and JSON-able dicts, in order."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            arr = np.ascontiguousarray(part)
            h.update(str((arr.dtype.str, arr.shape)).encode())
            h.update(arr.tobytes())
        elif isinstance(part, (bytes, bytearray)):
            h.update(part)
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"\x00")
    return h.hexdigest()[:20]


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """Write ``arrays`` to ``path`` (.npz) through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write text to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_npz(path: str | os.PathLike, required: tuple[str, ...] = ()) -> dict[str, np.ndarray] | None:
    """Load a cache file into a dict, or return ``None`` (and delete it) if it is unreadable.

    ``required`` keys must all be present, otherwise the file counts as corrupt.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
        missing = [k for k in required if k not in out]
        if missing:
            raise KeyError(f"missing keys {missing}")
        return out
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        log.warning("cache file %s is unreadable (%s); deleting and recomputing", path, exc)
        try:
            path.unlink()
        except OSError:
            pass
        return None


def cached_npz(cache_dir: str | os.PathLike | None, key: str, compute: Callable[[], dict[str, np.ndarray]],
               required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Return ``compute()``, memoised in ``cache_dir/<key>.npz`` (no cache when dir is None)."""
    if cache_dir is None:
        return compute()
    path = Path(cache_dir) / f"{key}.npz"
    hit = load_npz(path, required)
    if hit is not None:
        return hit
    result = compute()
    atomic_save_npz(path, **result)
    return result
