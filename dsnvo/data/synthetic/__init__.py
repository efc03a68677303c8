"""Procedural street world rendered by ray casting (Open3D / Embree).

A seeded generator lays a road ribbon (asphalt, lane markings) along a camera
path, with kerbs, sidewalks, building facades with windows on both sides,
poles, parked cars (boxes), trees (prism trunk + jittered sphere crown) and a
sky. Each frame is rendered by casting one ray per pixel with
``open3d.t.geometry.RaycastingScene``; the hit's texture coordinates (metres,
interpolated from per-vertex attributes with Embree's barycentric ``(u, v)``)
drive procedural shading in one compiled (numba) per-pixel kernel: a 1/f
("pink", natural-image spectrum) periodic noise tile sampled bilinearly (a
blurred copy for distant, aliasing-prone hits) plus brick, window, paving-slab
and lane-marking patterns, lit by a Lambert sun + ambient term. Rays that hit
nothing are sky and get depth 0 (invalid, as in KITTI depth).

Modules, in pipeline order:

* :mod:`.presets` - :class:`SynthOptions`, :class:`PhotometricFaults`, the named
  presets :data:`PRESETS` (``sim00`` .. ``sim06``) and :func:`synth_camera`;
* :mod:`.path` - :func:`camera_path`, the camera poses along the road;
* :mod:`.mesh` - triangle-mesh accumulation (quads, boxes, prisms, spheres);
* :mod:`.shading` - materials, noise tiles and the numba shading kernel;
* :mod:`.scene` - :class:`StreetWorld`, the world's geometry and ray casting;
* :mod:`.render` - :func:`render_frames` with the photometric faults applied;
* :mod:`.sequence` - :func:`synthesize_sequence` (KITTI layout on disk) and the
  preset cache (:func:`ensure_preset`, :func:`default_cache_dir`).

Frames
------
*map* frame: x right, y down, z forward at the start of the path, road plane
``y = 0``. The camera starts at height ``camera_height`` (1.65 m, the KITTI
car) looking along the road. Poses are returned in the KITTI convention: the
*world* frame is the first camera frame (``poses[0] == identity``; the first
pose has no wobble, so world ``y`` is down and the road is at
``y_w = +camera_height``), camera axes x right, y down, z forward.

Default preset size is 640x192 (KITTI intrinsics 718.856/607.19/185.22 at
1241x376 resized to that size) to keep tests and the demo fast; any size can be
asked for (``SynthOptions.width/height``, ``--size``).
"""

from __future__ import annotations

from .path import camera_path
from .presets import KITTI_CX, KITTI_CY, KITTI_FX, KITTI_FY, KITTI_H, KITTI_W, PRESETS, PhotometricFaults, SynthOptions
from .presets import resolve, synth_camera
from .render import render_frames
from .scene import StreetWorld
from .sequence import default_cache_dir, ensure_preset, synthesize_sequence

#: former private name of :func:`resolve` (tests and benchmarks import it)
_resolve = resolve

__all__ = [
    "PhotometricFaults",
    "SynthOptions",
    "PRESETS",
    "StreetWorld",
    "camera_path",
    "synth_camera",
    "render_frames",
    "synthesize_sequence",
    "ensure_preset",
    "default_cache_dir",
    "resolve",
    "KITTI_FX",
    "KITTI_FY",
    "KITTI_CX",
    "KITTI_CY",
    "KITTI_W",
    "KITTI_H",
]
