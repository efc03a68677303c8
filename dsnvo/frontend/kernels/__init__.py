"""Numba kernels of the front end's hot loops, one module per stage.

Each stage that runs per feature or per seed is one kernel call per reference keyframe (or per
pyramid level), with the per-item geometry inside it, instead of a dozen numpy passes over
small arrays: :mod:`.patches` (feature alignment and the epipolar search), :mod:`.seeds` (the
depth filter's triangulation and seed update), :mod:`.align` (sparse image alignment),
:mod:`.pose` (motion-only pose optimisation) and :mod:`.image` (sampling, the pyramid's
half-sampling, projection), which the others share. :data:`KERNELS` lists the compiled entry
points; the warm-up (:mod:`dsnvo.frontend.warmup`) loads those a frame's stages call.
"""

from __future__ import annotations

from .align import align_level, align_normal_equations
from .image import half_sample, sample_bilinear
from .patches import affine_warp_batch, align2d_batch, align_features_kernel, clip_batch, epipolar_match_kernel, warp_patches
from .pose import pose_normal_equations
from .seeds import update_seed_group, update_seeds_batch

#: the kernels the stages call (each compiled on first use, or loaded from numba's cache)
KERNELS = ("half_sample", "sample_bilinear", "warp_patches", "align2d_batch", "affine_warp_batch", "clip_batch",
           "epipolar_match_kernel", "align_features_kernel", "update_seeds_batch", "update_seed_group",
           "align_normal_equations", "align_level", "pose_normal_equations")

__all__ = list(KERNELS)
