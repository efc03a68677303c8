"""``--depth`` specs to providers: :func:`make_provider`, :func:`split_depth_specs` and option checking.

The grammar is parsed by :class:`~.spec.DepthSpec`; the kinds and their options are in
:mod:`dsnvo.depth.providers`.
"""

from __future__ import annotations

import re

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DepthError

from .base import DepthProvider
from .network import DSNProvider, TorchScriptProvider
from .simple import FolderProvider, GTProvider, LidarProvider, NoneProvider, ScaleAdapter
from .spec import DepthSpec
from .stereo import StereoProvider


def _size_option(o: dict, spec: str, form: str) -> tuple[int, int] | None:
    """``size=AxB`` as ``(A, B)`` (``form`` names the order for the message); None when absent."""
    if "size" not in o:
        return None
    m = re.fullmatch(r"(\d+)x(\d+)", o["size"])
    if not m:
        raise ConfigError(f"depth provider {spec!r}: size must be {form}, got {o['size']!r}")
    return int(m.group(1)), int(m.group(2))


def _with_reference(p, o: dict, spec: str):
    """``p`` wrapped in a :class:`ScaleAdapter` for ``ref=stereo|gt``; else ``p``, noting an unknown scale."""
    ref = _reference(o.get("ref"), spec)
    if ref is not None:
        return ScaleAdapter(p, ref)
    if not p.metric:
        p.notes.append("scale unknown and no ref= given: depth is relative (metric=False)")
    return p


def _check_baseline(camera) -> None:
    """DepthError when a known camera has no stereo baseline (None: not known yet, no check)."""
    if camera is not None and not camera.baseline > 0:
        raise DepthError("depth provider stereo: the camera has no stereo baseline (monocular sequence?)")


def _float_option(o: dict, key: str, spec: str, what: str = "a number") -> float:
    """``float(o[key])``; ConfigError naming ``spec`` and ``what`` was expected otherwise."""
    try:
        return float(o[key])
    except ValueError:
        raise ConfigError(f"depth provider {spec!r}: {key} must be {what}, got {o[key]!r}") from None


#: the options ``_with_options`` takes per kind (``gt`` and others: the camera-height adapter only)
_KIND_OPTIONS = {"dsn": {"scale", "height", "sparse", "engine", "zoom", "calib", "adapt", "adapt_steps", "adapt_every",
                         "adapt_lr", "adapt_sparse", "adapt_sources", "adapt_level"},
                 "stereo": {"scale", "height", "lr", "corners", "sigma_rel"}}


def _with_options(ds: DepthSpec, *, camera, device, threads, camera_height):
    """``dsn[:CKPT],KEY=V,...`` / ``stereo,...`` / ``gt,...``. Options:

    * ``scale=height`` (+ ``height=H``): the camera-height scale adapter (any of the three);
    * ``scale=S`` (a number, stereo only): SGBM on images downscaled by S;
    * ``lr=0|1`` (stereo only): the left-right consistency check off / on (default on; off
      halves SGBM's cost, the texture and uniqueness tests stay);
    * ``corners=0|1`` (stereo only): 1 (default) matches only the pixels the front end
      samples (:mod:`.corner_stereo`), dense SGBM only where a map is read; 0: dense SGBM;
    * ``sigma_rel=R`` (stereo with ``corners=1`` only): the matches' relative depth error in their
      sigma (default 0.02, :class:`~.corner_stereo.CornerStereoProvider`);
    * ``engine=E``, ``sparse=DIR|none``, ``zoom=Z[+Z2...]`` (zoomed centre crops, see
      :class:`~.network.DSNProvider`) and ``calib=DIR`` (images calibrating
      ``engine=openvino-int8``): dsn only;
    * ``adapt=0|1`` (+ ``adapt_steps=N``, ``adapt_every=K``, ``adapt_lr=X``, ``adapt_sparse=W``,
      ``adapt_sources=keyframes|frames|both``, ``adapt_level=0|1``): the network adapted online to
      the drive (:mod:`dsnvo.depth.providers.adapt`; runs it in torch), dsn only, not with
      ``scale=height``.
    """
    kind, rest, spec = ds.kind, ds.arg, ds.text
    o = ds.checked(_KIND_OPTIONS.get(kind, {"scale", "height"}))
    for key in ("lr", "corners"):
        if key in o and o[key] not in ("0", "1"):
            raise ConfigError(f"depth provider {spec!r}: {key}= must be 0 or 1, got {o[key]!r}")
    height_scale = o.get("scale") == "height"
    if "height" in o and not height_scale:
        raise ConfigError(f"depth provider {spec!r}: height= needs scale=height")
    if kind == "dsn":
        adapt = _adapt_options(o, spec)
        engine = o.get("engine", "torch" if adapt is not None else "auto")
        inner = DSNProvider(rest or None, device=device, threads=threads, engine=engine,
                            sparse=o.get("sparse"), zoom=_zoom_option(o, spec), calib=o.get("calib"))
        if adapt is not None:
            from .adapt import AdaptiveDSN

            if height_scale:
                raise ConfigError(f"depth provider {spec!r}: adapt=1 does not combine with scale=height "
                                  "(the map's camera-height scale, frontend.camera_height, applies to it)")
            inner = AdaptiveDSN(inner, adapt)
    elif kind == "stereo":
        _check_baseline(camera)
        inner = _stereo_provider(o, spec, numeric_scale=not height_scale)
    else:
        inner = make_provider(spec.partition(",")[0], camera=camera, device=device, threads=threads)
    if not height_scale:
        if "scale" in o and kind != "stereo":
            raise ConfigError(f"depth provider {spec!r}: scale must be 'height' here, got {o['scale']!r}")
        return inner
    h = _float_option(o, "height", spec, "a number of metres") if "height" in o else camera_height
    if h is None:
        raise ConfigError(f"depth provider {spec!r}: scale=height needs the camera height: height=H (metres)")
    from .height import CameraHeightScale

    return CameraHeightScale(inner, h)


def _adapt_options(o: dict, spec: str):
    """The :class:`~dsnvo.depth.providers.adapt.AdaptOptions` of ``adapt=1`` and its ``adapt_*`` keys; None for
    ``adapt=0`` or absent (an ``adapt_*`` key without ``adapt=1`` is an error)."""
    from .adapt import AdaptOptions

    if o.get("adapt", "0") not in ("0", "1"):
        raise ConfigError(f"depth provider {spec!r}: adapt= must be 0 or 1, got {o['adapt']!r}")
    # spec key -> (AdaptOptions field, parser, what the value must be)
    keys = {"adapt_steps": ("steps", int, "a whole number"), "adapt_every": ("every", int, "a whole number"),
            "adapt_lr": ("lr", float, "a number"), "adapt_sparse": ("sparse_weight", float, "a number"),
            "adapt_sources": ("sources", str, "keyframes, frames or both"),
            "adapt_level": ("keep_level", lambda v: {"0": False, "1": True}[v], "0 or 1")}
    given = [k for k in keys if k in o]
    if o.get("adapt", "0") == "0":
        if given:
            raise ConfigError(f"depth provider {spec!r}: {given[0]}= needs adapt=1")
        return None
    kw = {}
    for k in given:
        field, parse, what = keys[k]
        try:
            kw[field] = parse(o[k])
        except (ValueError, KeyError):
            raise ConfigError(f"depth provider {spec!r}: {k} must be {what}, "
                              f"got {o[k]!r}") from None
    a = AdaptOptions(**kw)
    try:
        a.validate()
    except ConfigError as e:
        raise ConfigError(f"depth provider {spec!r}: {e}") from None
    return a


def _zoom_option(o: dict, spec: str) -> tuple:
    """``zoom=Z`` or ``zoom=Z1+Z2+...`` (dsn's zoomed centre crops); ``zoom=1`` or absent: none."""
    if "zoom" not in o:
        return ()
    try:
        zs = tuple(float(z) for z in o["zoom"].split("+"))
    except ValueError:
        raise ConfigError(f"depth provider {spec!r}: zoom must be a number or numbers joined by '+', got {o['zoom']!r}") from None
    return tuple(z for z in zs if z != 1.0)


def _stereo_provider(o: dict, spec: str, numeric_scale: bool = True):
    """``stereo`` with its options ``o`` (``scale=S`` when ``numeric_scale``, ``lr=``, ``corners=``,
    ``sigma_rel=``): matched at the corners (:class:`~.corner_stereo.CornerStereoProvider`) unless
    ``corners=0``."""
    from .corner_stereo import CornerStereoProvider

    downscale = _float_option(o, "scale", spec, "a number or 'height'") if numeric_scale and "scale" in o else 1.0
    dense = StereoProvider(downscale=downscale, lr_check=o.get("lr", "1") == "1")
    if o.get("corners", "1") == "0":
        if "sigma_rel" in o:
            raise ConfigError(f"depth provider {spec!r}: sigma_rel= is the corner matches' (corners=1), not SGBM's")
        return dense
    if "sigma_rel" not in o:
        return CornerStereoProvider(dense)
    try:
        return CornerStereoProvider(dense, sigma_rel=_float_option(o, "sigma_rel", spec))
    except ConfigError as e:
        raise ConfigError(f"depth provider {spec!r}: {e}") from None


def split_depth_specs(text: str) -> list[str]:
    """Split a comma-separated list of provider specs.

    ``KEY=VALUE`` parts belong to the spec before them:
    ``"dsn,scale=height,none,stereo"`` -> ``["dsn,scale=height", "none", "stereo"]``.

    Parameters
    ----------
    text : str
        The ``--depth`` value (empty parts are ignored).

    Returns
    -------
    list of str
        One spec per provider.
    """
    out: list[str] = []
    for part in (p.strip() for p in (text or "").split(",")):
        if not part:
            continue
        if "=" in part and out:
            out[-1] += "," + part
        else:
            out.append(part)
    return out


def _reference(name: str | None, spec: str):
    """The metric reference provider of ``ref=stereo|gt`` (None for no ``ref``)."""
    if name is None:
        return None
    if name == "stereo":
        return StereoProvider()
    if name == "gt":
        return GTProvider()
    raise ConfigError(f"depth provider {spec!r}: ref must be stereo or gt, got {name!r}")


def make_provider(spec: str, *, camera: PinholeCamera | None = None, device: str = "cpu", threads=None,
                  camera_height: float | None = None) -> DepthProvider:
    """Build the provider named by ``spec`` (grammar in :mod:`dsnvo.depth.providers`).

    Parameters
    ----------
    spec : str
        One provider spec, e.g. ``"dsn"``, ``"stereo,scale=0.5"``,
        ``"torchscript:net.pt,output=inverse,ref=stereo"``.
    camera : PinholeCamera, optional
        The sequence's camera; ``stereo`` checks its baseline here when given.
    device : str
        Torch device of network providers.
    threads : int, optional
        Torch CPU threads of network providers.
    camera_height : float, optional
        Metres: what ``scale=height`` rescales to; ``height=H`` in the spec overrides it.

    Returns
    -------
    DepthProvider
        The provider, possibly wrapped (:class:`ScaleAdapter`,
        :class:`~dsnvo.depth.providers.height.CameraHeightScale`).

    Raises
    ------
    ConfigError
        For an unknown provider or option, or a malformed value.
    DepthError
        For a stereo provider on a camera without baseline, a missing folder.
    """
    ds = DepthSpec.parse(spec)
    spec, kind, rest = ds.text, ds.kind, ds.arg
    if kind in ("dsn", "stereo", "gt") and ds.options:
        return _with_options(ds, camera=camera, device=device, threads=threads, camera_height=camera_height)
    if kind in ("none", "gt", "stereo", "lidar") and rest:
        raise ConfigError(f"depth provider {spec!r}: {kind} takes no {kind}:ARG")
    if kind in ("none", "gt"):
        ds.checked(set())
    if kind == "none":
        return NoneProvider()
    if kind == "gt":
        return GTProvider()
    if kind == "lidar":
        o = ds.checked({"fill"})
        try:
            return LidarProvider(int(o.get("fill", 7)))
        except ValueError:
            raise ConfigError(f"depth provider {spec!r}: fill must be a whole number of pixels") from None
    if kind == "stereo":  # with options (scale=S, lr=, corners=, scale=height): _with_options
        _check_baseline(camera)
        return _stereo_provider({}, spec)
    if kind == "dsn":
        return DSNProvider(rest or None, device=device, threads=threads)
    if not rest and not ds.registered:
        raise ConfigError(f"depth provider {spec!r}: {kind} needs {kind}:{_ARG_NAMES[kind]}")
    if kind == "torchscript":
        o = ds.checked({"output", "scale", "size", "ref", "input"})
        scale = _float_option(o, "scale", spec) if "scale" in o else None
        size = _size_option(o, spec, "HxW")
        p = TorchScriptProvider(rest, o.get("output", "depth"), scale, size, device, threads, o.get("input", "rgb"))
        return _with_reference(p, o, spec)
    if kind == "onnx":
        from .onnx import ONNX_OPTIONS, OnnxProvider

        o = ds.checked(ONNX_OPTIONS)
        size = _size_option(o, spec, "WxH")
        scale = _float_option(o, "scale", spec) if "scale" in o else None
        p = OnnxProvider(rest, input=o.get("input"), size=size, output=o.get("output"), scale=scale, threads=threads)
        return _with_reference(p, o, spec)
    if kind == "monodepth2":
        from .monodepth2 import Monodepth2Provider

        o = ds.checked({"scale", "min", "max", "ref"})
        sc = o.get("scale")
        if sc is not None and sc != "stereo":
            sc = _float_option(o, "scale", spec, "a number or 'stereo'")
        p = Monodepth2Provider(rest, scale=sc, threads=threads,
                               min_depth=_float_option(o, "min", spec) if "min" in o else 0.1,
                               max_depth=_float_option(o, "max", spec) if "max" in o else 100.0)
        return _with_reference(p, o, spec)
    if kind == "folder":
        o = ds.checked({"ref"})
        ref = _reference(o.get("ref"), spec)
        p = FolderProvider(rest, metric=ref is None)
        return ScaleAdapter(p, ref) if ref is not None else p
    from .plugin import PythonProvider, registered_providers

    if ds.registered:  # registered by an installed package (entry point group dsnvo.depth_providers)
        return PythonProvider(registered_providers()[ds.registered], ds.opts, spec)
    return PythonProvider(rest, ds.opts, spec)


#: what ``KIND:`` must be followed by, for the message of a spec without it
_ARG_NAMES = {"torchscript": "FILE", "onnx": "FILE", "monodepth2": "DIR", "folder": "DIR", "python": "MODULE:CALLABLE"}
