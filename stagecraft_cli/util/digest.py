"""Content digests (sha256) for files and arrays, cached by (path, size, mtime)."""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

import numpy as np

_CHUNK = 1 << 20


@lru_cache(maxsize=4096)
def _file_digest(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_CHUNK):
            h.update(block)
    return "sha256:" + h.hexdigest()


def file_digest(path: str | Path) -> str:
    st = Path(path).stat()
    return _file_digest(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


def files_digest(paths: list[str | Path]) -> str:
    """One digest over several files (sorted by path)."""
    h = hashlib.sha256()
    for p in sorted(str(p) for p in paths):
        h.update(Path(p).name.encode())
        h.update(file_digest(p).encode())
    return "sha256:" + h.hexdigest()


def array_digest(a: np.ndarray) -> str:
    """Digest of an image's pixels, shape and dtype (for caching model answers by image)."""
    h = hashlib.sha256()
    h.update(str((a.shape, a.dtype.str)).encode())
    h.update(np.ascontiguousarray(a).tobytes())
    return "sha256:" + h.hexdigest()


def bytes_digest(b: bytes) -> str:
    return "sha256:" + hashlib.sha256(b).hexdigest()
