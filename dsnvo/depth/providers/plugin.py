"""A user's own depth network in Python: ``python:MODULE:CALLABLE[,key=value...]`` and the
``dsnvo.depth_providers`` entry-point group of installed packages.

``MODULE`` is an importable module (``my_pkg.depth``) or a ``.py`` file (``./my_net.py``);
``CALLABLE`` is one of:

* a class (or factory) called once with the spec's ``key=value`` options as keyword
  arguments (strings) that returns a *provider*: an object with ``predict(frame, camera)``
  returning a :class:`~dsnvo.core.types.DepthMap`, an (H, W) depth array in metres, or a
  ``(depth, sigma)`` pair (``frame.image`` grey, ``frame.color`` RGB or None); optional
  attributes ``name``, ``metric`` (default True), ``notes``, ``grey_input``;
* a function ``f(rgb, camera, **options)`` of the (H, W, 3) uint8 RGB image (the grey image
  in three channels when the sequence has no colour) returning the same.

Installed packages register a provider under a name in their metadata::

    [project.entry-points."dsnvo.depth_providers"]
    mynet = "my_pkg.depth:MyNet"

and ``--depth mynet[,key=value...]`` then loads it the same way; ``dsnvo depth list`` shows
the registered names. The output is checked as every provider's: the frame's size, metres
(:func:`~.base.check_depth_units` when ``metric``), invalid pixels 0.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DepthError
from dsnvo.core.types import DepthMap, Frame

from .base import check_size, check_depth_units, frame_rgb, sanitize_depth

__all__ = ["ENTRY_POINT_GROUP", "PythonProvider", "registered_providers", "load_callable"]

#: the entry-point group installed packages register depth providers in
ENTRY_POINT_GROUP = "dsnvo.depth_providers"


def registered_providers() -> dict[str, str]:
    """Name -> ``module:attr`` of every provider registered in :data:`ENTRY_POINT_GROUP`."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def _import(module: str, spec: str):
    if module.endswith(".py"):
        path = Path(module).expanduser()
        if not path.is_file():
            raise ConfigError(f"depth provider {spec!r}: {path}: no such Python file")
        name = f"dsnvo_user_{path.stem}"
        mspec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(mspec)
        sys.modules[name] = mod
        try:
            mspec.loader.exec_module(mod)
        except Exception as exc:
            raise ConfigError(f"depth provider {spec!r}: {path} failed to import: {type(exc).__name__}: {exc}") from None
        return mod
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(f"depth provider {spec!r}: module {module!r} cannot be imported ({exc})") from None


def load_callable(target: str, spec: str):
    """The object ``MODULE:ATTR`` names (``ATTR`` may be dotted); ConfigError naming ``spec`` otherwise."""
    module, sep, attr = target.rpartition(":")
    if not sep or not module or not attr:
        raise ConfigError(f"depth provider {spec!r}: expected python:MODULE:CALLABLE, got {target!r}")
    obj = _import(module, spec)
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"depth provider {spec!r}: {module} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ConfigError(f"depth provider {spec!r}: {target} is not callable")
    return obj


class PythonProvider:
    """A user's provider class or depth function behind the provider interface (module docstring).

    Parameters
    ----------
    target : ``MODULE:CALLABLE``. options : keyword arguments for it (strings). spec : the spec,
    for messages and the provider's name.
    """

    def __init__(self, target: str, options: dict | None = None, spec: str | None = None):
        self.spec = spec or f"python:{target}"
        obj = load_callable(target, self.spec)
        options = dict(options or {})
        self.fn = None
        self.impl = None
        if inspect.isclass(obj) or hasattr(obj, "predict"):
            try:
                self.impl = obj(**options) if inspect.isclass(obj) else obj
            except TypeError as exc:
                raise ConfigError(f"depth provider {self.spec!r}: {target}({', '.join(options)}): {exc}") from None
            if not callable(getattr(self.impl, "predict", None)):
                raise ConfigError(f"depth provider {self.spec!r}: {target}() returned an object without predict(frame, camera)")
        else:
            self.fn, self.options = obj, options
        src = self.impl if self.impl is not None else obj
        self.name = str(getattr(src, "name", self.spec))
        self.metric = bool(getattr(src, "metric", True))
        self.has_sigma = bool(getattr(src, "has_sigma", False))
        self.grey_input = getattr(src, "grey_input", True)
        own = list(getattr(src, "notes", []) or [])
        self.notes = own + [f"Python provider {target}" + (f" with {options}" if options else "")]

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """The user's depth for ``frame``, checked (size, units) and sanitised."""
        try:
            out = self.impl.predict(frame, camera) if self.impl is not None else self.fn(frame_rgb(frame), camera,
                                                                                           **self.options)
        except DepthError:
            raise
        except Exception as exc:
            raise DepthError(f"depth provider {self.name}: frame {frame.index}: {type(exc).__name__}: {exc}") from None
        if isinstance(out, DepthMap):
            d, s = out.depth, out.sigma
        elif isinstance(out, tuple) and len(out) == 2:
            d, s = out
        else:
            d, s = out, None
        d = np.asarray(d, dtype=np.float32)
        if d.ndim != 2:
            raise DepthError(f"depth provider {self.name}: frame {frame.index}: depth must be (H, W), got {d.shape}")
        d = sanitize_depth(d)
        check_size(d, frame, self.name)
        if self.metric:
            check_depth_units(d, self.name)
        if s is not None:
            s = sanitize_depth(np.asarray(s, dtype=np.float32))
            check_size(s, frame, self.name)
        return DepthMap(d, s)
