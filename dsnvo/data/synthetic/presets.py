"""Settings of a synthetic sequence and the named presets ``sim00`` .. ``sim06``.

:class:`SynthOptions` holds the camera path, world-density and image settings of
one sequence, :class:`PhotometricFaults` the optional seeded photometric
disturbances; :data:`PRESETS` names the sequences the tests, the demo and the
benchmarks use. :func:`synth_camera` gives the KITTI camera resized to a
config's image size, :func:`resolve` turns a preset name or config plus
overrides into ``(name, config)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError

#: KITTI odometry intrinsics (sequences 00-02) at the full 1241x376 size.
KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY = 718.856, 718.856, 607.1928, 185.2157
KITTI_W, KITTI_H = 1241, 376


@dataclass
class PhotometricFaults:
    """Seeded photometric disturbances for robustness tests.

    All changes act on linear radiance before the 1/2.2 gamma:

    exposure_jumps : list of ``(frame, stops)``: from ``frame`` on, the exposure
        is multiplied by ``2**stops`` (cumulative), e.g. ``(80, +2.0)``.
    gain_steps : list of ``(frame, factor)``: sensor gain multiplied by
        ``factor`` from ``frame`` on (cumulative).
    black_frames : frame indices rendered all black (sensor drop-out); depth
        and pose stay valid.
    exposure_drift : amplitude in stops of a slow sinusoidal exposure drift.
    noise_sigma : std of additive Gaussian sensor noise, grey levels (0-255).
    vignetting : relative brightness loss in the image corners (0 = none,
        0.3 = corners 30 % darker), ``1 - k r^2`` with r = 1 at the corner.
    """

    exposure_jumps: list = field(default_factory=list)
    gain_steps: list = field(default_factory=list)
    black_frames: list = field(default_factory=list)
    exposure_drift: float = 0.0
    noise_sigma: float = 0.0
    vignetting: float = 0.0


@dataclass
class SynthOptions:
    """One synthetic sequence: camera path, world generator and image settings.

    path : "straight" | "scurve" | "turns" | "loop" (rounded 320 m x 220 m
        rectangle, perimeter 1045.7 m) | "highway" (long straight with gentle
        curves: heading 0.06 rad * sin(2 pi s / 800 m)).
    n_frames : number of frames (10 Hz, timestamps 0.1 s apart).
    width, height : image size, px. Intrinsics are KITTI's at 1241x376 resized
        to this size (:func:`synth_camera`).
    speed : mean distance travelled per frame, metres (varies +-25 %, clipped
        to 0.5-1.5 m/frame).
    seed : seeds the world, the path wobble and the photometric noise.
    photometric : optional :class:`PhotometricFaults`.
    baseline : stereo baseline, metres (KITTI 0.54).
    camera_height : camera height above the road, metres (KITTI 1.65).
    lane_offset : lateral offset of the camera from the road centreline, metres
        (positive = right lane).
    wobble_deg : amplitude of the pitch/roll/yaw wobble, degrees.
    building_gap, tree_prob, car_prob, pole_spacing : world density knobs
        (mean gap between buildings in metres, probability of a tree / parked
        car per slot, distance between poles in metres).
    guard_rail : a steel guard rail (0.45-0.80 m high) 0.6 m outside both kerbs.
    """

    path: str = "straight"
    n_frames: int = 200
    width: int = 640
    height: int = 192
    speed: float = 1.0
    seed: int = 0
    photometric: PhotometricFaults | None = None
    baseline: float = 0.54
    camera_height: float = 1.65
    lane_offset: float = 1.75
    wobble_deg: float = 0.4
    building_gap: float = 2.0
    tree_prob: float = 0.5
    car_prob: float = 0.35
    pole_spacing: float = 25.0
    guard_rail: bool = False

    def __post_init__(self):
        if self.path not in ("straight", "scurve", "turns", "loop", "highway"):
            raise ConfigError(f"SynthOptions.path must be straight|scurve|turns|loop|highway, got {self.path!r}")
        if self.n_frames < 1:
            raise ConfigError(f"SynthOptions.n_frames must be >= 1, got {self.n_frames}")
        if self.width < 8 or self.height < 8:
            raise ConfigError(f"SynthOptions size must be at least 8x8, got {self.width}x{self.height}")
        if not (0.1 <= self.speed <= 3.0):
            raise ConfigError(f"SynthOptions.speed must be in [0.1, 3] m/frame, got {self.speed}")


PRESETS: dict[str, SynthOptions] = {
    # straight street, 200 frames (~200 m)
    "sim00": SynthOptions(path="straight", n_frames=200, speed=1.0, seed=0),
    # S-curve, denser trees
    "sim01": SynthOptions(path="scurve", n_frames=300, speed=1.0, seed=1, tree_prob=0.7),
    # 90-degree turns (radius 18 m) between 60 m straights
    "sim02": SynthOptions(path="turns", n_frames=400, speed=0.9, seed=2, car_prob=0.5),
    # closed loop > 1 km (1045.7 m perimeter), 1150 frames revisit the start
    "sim03": SynthOptions(path="loop", n_frames=1150, speed=1.0, seed=3),
    # photometric faults: exposure jumps +-2 stops, black frames, gain steps, noise, vignetting
    "sim04": SynthOptions(
        path="scurve",
        n_frames=250,
        speed=1.1,
        seed=4,
        photometric=PhotometricFaults(
            exposure_jumps=[(60, 2.0), (90, -2.0), (150, -2.0), (180, 2.0)],
            gain_steps=[(120, 1.5), (200, 1 / 1.5)],
            black_frames=[100, 101, 210],
            exposure_drift=0.3,
            noise_sigma=2.0,
            vignetting=0.3,
        ),
    ),
    # faster, sparser street with mild sensor noise and vignetting
    "sim05": SynthOptions(
        path="turns",
        n_frames=300,
        speed=1.4,
        seed=5,
        building_gap=6.0,
        tree_prob=0.3,
        car_prob=0.2,
        pole_spacing=18.0,
        photometric=PhotometricFaults(noise_sigma=1.0, vignetting=0.15),
    ),
    # highway: 27 m/s at 10 Hz (2.7 m/frame), long straight with gentle curves, guard rails,
    # sparse roadside (few buildings, trees, cars, poles), mild sensor noise
    "sim06": SynthOptions(
        path="highway",
        n_frames=300,
        speed=2.7,
        seed=6,
        building_gap=40.0,
        tree_prob=0.15,
        car_prob=0.1,
        pole_spacing=40.0,
        guard_rail=True,
        photometric=PhotometricFaults(noise_sigma=1.0),
    ),
}


def synth_camera(config: SynthOptions) -> PinholeCamera:
    """KITTI intrinsics (1241x376) resized to ``config``'s size, with its baseline.

    Parameters
    ----------
    config : SynthOptions
        Supplies ``width``, ``height`` (px) and ``baseline`` (m).

    Returns
    -------
    PinholeCamera
        The camera the sequence is rendered with.
    """
    full = PinholeCamera(KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY, KITTI_W, KITTI_H, config.baseline)
    if (config.width, config.height) == (KITTI_W, KITTI_H):
        return full
    return full.resized(config.width, config.height)


def resolve(name_or_config, n_frames=None, size=None, seed=None) -> tuple[str, SynthOptions]:
    """Sequence name and configuration of a preset name or a config, with overrides applied.

    Parameters
    ----------
    name_or_config : str or SynthOptions
        A key of :data:`PRESETS`, or a config (named ``synth_<path>_<seed>``).
    n_frames : int, optional
        Overrides ``n_frames``.
    size : (int, int), optional
        ``(width, height)`` in pixels, overrides the image size.
    seed : int, optional
        Overrides ``seed``.

    Returns
    -------
    (str, SynthOptions)
        The sequence name and the resolved config (the preset object itself when
        nothing is overridden).

    Raises
    ------
    ConfigError
        For an unknown preset name.
    """
    if isinstance(name_or_config, SynthOptions):
        name, cfg = f"synth_{name_or_config.path}_{name_or_config.seed}", name_or_config
    else:
        name = str(name_or_config)
        if name not in PRESETS:
            raise ConfigError(f"unknown synthetic preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
        cfg = PRESETS[name]
    kw = {}
    if n_frames is not None:
        kw["n_frames"] = int(n_frames)
    if size is not None:
        kw["width"], kw["height"] = int(size[0]), int(size[1])
    if seed is not None:
        kw["seed"] = int(seed)
    return name, (replace(cfg, **kw) if kw else cfg)

