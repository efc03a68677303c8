"""The pipeline's configuration tree: one small dataclass per part, composed in :class:`PipelineOptions`.

Each field is documented by a ``name : text`` entry of its class's docstring (what
:func:`dsnvo.core.config.field_docs` reads, and ``dsnvo config show`` prints).
Layers, lowest first: defaults <- ``preset`` (``dsnvo/configs/*.toml``) <- config file <-
``extra`` (explicit CLI flags) <- ``--set key=value`` overrides (:func:`build_config`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dsnvo.backend.ba import BAOptions
from dsnvo.configs import presets
from dsnvo.core import config as cfgmod
from dsnvo.core.errors import ConfigError
from dsnvo.frontend.options import FrontendOptions


@dataclass
class DataOptions:
    """Where sequences are read from.

    root : Dataset root in the KITTI Odometry layout (ROOT/sequences/NN); --data, then $DSNVO_DATA override it.
    cache : Directory for generated synthetic presets (default $DSNVO_CACHE or ~/.cache/dsnvo/synthetic).
    color : Read the colour cameras (image_2/3) instead of the grey ones (image_0/1).
    """

    root: str = ""
    cache: str = ""
    color: bool = False


@dataclass
class DepthOptions:
    """The depth provider of a run.

    provider : Depth source: dsn[:CKPT], torchscript:FILE, onnx:FILE, folder:DIR, stereo, gt, lidar, none.
    device : Torch device of network providers (cpu, cuda).
    check_units : Stop when a provider's depth looks like millimetres or inverse depth.
    """

    provider: str = "dsn"
    device: str = "cpu"
    check_units: bool = True


@dataclass
class BackendOptions:
    """Keyframe bundle adjustment (GTSAM).

    enabled : Local bundle adjustment after every new keyframe (--ba/--no-ba).
    window : Keyframes in the local BA window.
    depth_priors : Add each point's predicted depth in its first keyframe as a factor.
    final_ba : Full BA over all keyframes at the end of the run (--final-ba).
    async_merge_frames : 0: BA inline after each keyframe (synchronous). K > 0: the keyframe's BA runs in a
        worker process and its result is merged just before frame keyframe+K is tracked (waiting for the worker
        if needed), so a run is identical for a given K whatever the machine speed. One BA in flight; a keyframe
        made meanwhile gets its BA at that merge.
    ba : Optimiser options (noise, robust kernel, outlier threshold).
    """

    enabled: bool = True
    window: int = 10
    depth_priors: bool = True
    final_ba: bool = False
    async_merge_frames: int = 0
    ba: BAOptions = field(default_factory=BAOptions)


@dataclass
class RunOptions:
    """Run control: seed, output root, threads, front end, snapshots.

    seed : Seed of every random generator (OpenCV RANSAC, torch, numpy).
    out : Output root; a run writes OUT/<seq>/<run-name>/.
    threads : Threads for numpy/OpenCV/torch; fixed so results are reproducible.
    frontend : Front end: "semidirect" (dsnvo's CNN-SVO) or "classical" (OpenCV FAST+KLT+PnP baseline, no depth
        prior).
    snapshot_every : Keyframes between resume snapshots (0: never).
    snapshot_min_s : ... and at least this many seconds of the frame loop since the last one (or the
        start): pickling the state costs ~0.1 s at 1241x376, so a short run writes few or none, and a
        crash loses at most about this much work (the per-frame outputs are written as they come).
    progress : Progress bar on a terminal (never when stderr is not a tty).
    strict : Input mismatches that are otherwise a warning in the run's notes are errors (a
        colour-trained network on a sequence without image_2).
    prefetch : Frames read ahead in a background thread (PNG decoding overlaps tracking; the run
        is unchanged); 0: read in line.
    """

    seed: int = 0
    out: str = "runs"
    threads: int = 1
    frontend: str = "semidirect"
    snapshot_every: int = 5
    snapshot_min_s: float = 10.0
    progress: bool = True
    strict: bool = False
    prefetch: int = 2


@dataclass
class PipelineOptions:
    """The whole configuration of one run (written to ``config.toml`` in the run directory).

    data : Where sequences are read from.
    depth : Depth provider.
    frontend : Semi-direct tracking and mapping.
    backend : GTSAM bundle adjustment.
    run : Run control.
    """

    data: DataOptions = field(default_factory=DataOptions)
    depth: DepthOptions = field(default_factory=DepthOptions)
    frontend: FrontendOptions = field(default_factory=FrontendOptions)
    backend: BackendOptions = field(default_factory=BackendOptions)
    run: RunOptions = field(default_factory=RunOptions)


def preset_layer(name: str) -> dict:
    """The configuration layer of preset ``name`` (:func:`dsnvo.configs.presets`); ConfigError when
    unknown."""
    known = presets()
    if name not in known:
        raise ConfigError(f"--preset: unknown preset {name!r}; presets: {', '.join(sorted(known))}")
    data = dict(cfgmod.load_file(known[name]))
    data.pop("aliases", None)
    return data


def load_config(file: str | None = None, overrides: list[str] | None = None, extra: dict | None = None) -> PipelineOptions:
    """Resolve a :class:`PipelineOptions`: defaults <- ``file`` <- ``extra`` <- ``overrides``.

    Parameters
    ----------
    file : str, optional
        TOML, YAML or JSON config file.
    overrides : list of str, optional
        ``KEY=VALUE`` items (``--set``), e.g. ``frontend.max_features=150``.
    extra : dict, optional
        Nested dict applied between the file and the overrides (explicit CLI flags).

    Returns
    -------
    PipelineOptions
        The checked configuration; :class:`~dsnvo.core.errors.ConfigError` on an unknown key or bad type.
    """
    return cfgmod.resolve(PipelineOptions, file, overrides, extra)


def build_config(*, preset: str | None = None, file: str | None = None, extra: dict | None = None,
                 overrides: list[str] | None = None) -> PipelineOptions:
    """Resolve a :class:`PipelineOptions` with an optional preset layer under the file.

    Parameters
    ----------
    preset : str, optional
        A preset of :func:`dsnvo.configs.presets` (``cnn-svo``, alias ``paper``), applied right above the defaults.
    file, extra, overrides
        As in :func:`load_config`.

    Returns
    -------
    PipelineOptions
        defaults <- preset <- file <- extra <- overrides.
    """
    if not preset:
        return load_config(file, overrides, extra)
    data = cfgmod.merge({}, preset_layer(preset))
    if file:
        data = cfgmod.merge(data, cfgmod.load_file(file))
    data = cfgmod.merge(data, extra or {})
    data = cfgmod.merge(data, cfgmod.parse_overrides(overrides or []))
    return cfgmod.build(PipelineOptions, data)


#: The introduction of the generated reference page (docs/configuration.md).
REFERENCE_INTRO = """\
Every option of `dsnvo run` / `dsnvo compare`, generated from the option classes by
`dsnvo config doc --out docs/configuration.md` (a test fails when this page and the code
disagree). Set a key in a TOML or YAML file given with `--config` (`[frontend]` then
`kf_min_dist = 0.1`), or on the command line with `--set frontend.kf_min_dist=0.1`; the order
is defaults, `--preset`, `--config`, flags, `--set`. Unknown keys and wrong types stop with
exit code 2 naming the key. `dsnvo config show` prints the resolved tree of a configuration;
every run writes its own as `config.toml`. Lengths are in metres, image quantities in pixels
at full resolution unless a row says otherwise."""


def config_reference() -> str:
    """The Markdown configuration reference of :class:`PipelineOptions` at its defaults."""
    from dsnvo.core.config import reference

    return reference(PipelineOptions(), intro=REFERENCE_INTRO)

