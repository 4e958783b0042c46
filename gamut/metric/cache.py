"""On-disk cache of precomputed metric operators (atomic writes, verified reads).

Directory: ``$PRINTERD_CACHE``, else ``$XDG_CACHE_HOME/printerd``, else ``~/.cache/printerd``.
Each entry is an ``.npz`` holding the array and the SHA-256 of its bytes; a file that cannot
be read, has the wrong shape, or whose checksum does not match is treated as absent (and then
rebuilt and replaced by the caller), never trusted. Entries are written with
:func:`common.atomic.atomic_file`, so a reader never sees a half-written file.
"""

from __future__ import annotations

import hashlib
import os
import warnings
import zipfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.atomic import atomic_file

__all__ = ["cache_dir", "load_array", "save_array"]


def cache_dir() -> Path:
    """The cache directory (not created here)."""
    env = os.environ.get("PRINTERD_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "printerd"
    return Path.home() / ".cache" / "printerd"


def _digest(arr: NDArray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def load_array(path: Path, shape: tuple[int, ...]) -> NDArray[np.float64] | None:
    """The cached float64 array at ``path`` if present and intact, else ``None``."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            arr = np.array(npz["array"], dtype=np.float64)
            digest = str(npz["sha256"])
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        warnings.warn(f"ignoring unreadable cache file {path.name}: {exc}", RuntimeWarning, stacklevel=3)
        return None
    if arr.shape != shape or digest != _digest(arr) or not np.all(np.isfinite(arr)):
        warnings.warn(f"ignoring corrupt cache file {path.name} (shape or checksum mismatch)", RuntimeWarning, stacklevel=3)
        return None
    return arr


def save_array(path: Path, arr: NDArray[np.float64]) -> bool:
    """Write ``arr`` atomically to ``path``; ``False`` (with a warning) if the cache is not writable."""
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, array=arr, sha256=np.array(_digest(arr)))
    except OSError as exc:
        warnings.warn(f"could not write cache file {path.name}: {exc}", RuntimeWarning, stacklevel=3)
        return False
    return True
