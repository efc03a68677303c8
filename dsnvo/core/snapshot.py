"""Resumable-run snapshots of dsnvo's own state, loaded with a restricted unpickler.

A snapshot is written by dsnvo itself (atomically) into the run directory so
that ``dsnvo run --resume`` can continue after a crash or SIGKILL. Because the
file lives in a user-writable directory, loading never trusts it: only classes
from the ``dsnvo`` package, numpy's array reconstruction and a few builtins
may be instantiated; anything else raises :class:`DataError`.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

from .errors import DataError
from .fileio import atomic_write_bytes

_ALLOWED_MODULE_PREFIXES = ("dsnvo.",)
_ALLOWED = {
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"), ("builtins", "slice"),
    ("builtins", "range"), ("builtins", "bytearray"),
    ("collections", "OrderedDict"), ("collections", "deque"), ("collections", "defaultdict"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy", "bool_"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
    ("numpy.random._pickle", "__randomstate_ctor"), ("numpy.random._pickle", "__generator_ctor"),
    ("numpy.random._pickle", "__bit_generator_ctor"),
    ("copyreg", "_reconstructor"), ("builtins", "object"),
}
_NUMPY_DTYPES = ("numpy.dtypes",)


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        """Resolve a pickled global only for dsnvo classes and an allow-list of builtins / numpy; else ``UnpicklingError``."""
        if module.startswith(_ALLOWED_MODULE_PREFIXES) or (module, name) in _ALLOWED or module in _NUMPY_DTYPES:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"forbidden global {module}.{name}")


def save_snapshot(path: str | Path, obj) -> None:
    """Pickle ``obj`` to ``path`` atomically (temp file + fsync + rename)."""
    atomic_write_bytes(path, pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def load_snapshot(path: str | Path):
    """Load a snapshot written by :func:`save_snapshot`; refuse foreign content."""
    path = Path(path)
    try:
        data = path.read_bytes()
        return _RestrictedUnpickler(io.BytesIO(data)).load()
    except FileNotFoundError:
        raise DataError(f"{path}: resume snapshot not found") from None
    except Exception as e:  # corrupt or foreign
        raise DataError(f"{path}: not a valid dsnvo resume snapshot ({e})") from None
