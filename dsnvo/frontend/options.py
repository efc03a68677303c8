"""Options of the semi-direct front end: per-stage dataclasses composed into :class:`FrontendOptions`.

Each stage keeps its options beside its code (rpg_svo ``DepthFilter::Options``):

=====================  ==========================================  ================================
class                  stage                                       module
=====================  ==========================================  ================================
``AlignOptions``       pyramid, sparse image alignment             :mod:`.sparse_align`
``FeatureOptions``     feature grid, patches, corner detection     :mod:`.features`
``ReprojectOptions``   map reprojection, feature alignment         :mod:`.reprojector`
``PoseOptions``        pose and structure optimisation             :mod:`.pose_optimizer`
``KeyframeOptions``    keyframe selection, active window           :mod:`.mapping`
``SeedOptions``        depth filter and seeds                      :mod:`.depth_filter`
``QualityOptions``     tracking quality                            :mod:`.tracking`
``RelocOptions``       relocalisation, keeping a map after a loss  :mod:`.relocalizer`
``InitOptions``        two-view / standby initialisation           :mod:`.two_view`
``BAExportOptions``    depth priors of the BA problem              :mod:`.ba_export`
``ScaleOptions``       scale from the camera height over the map   :mod:`.ground_scale`
``CorrectionOptions``  the network's depth corrected by the map    :mod:`.depth_correction`
=====================  ==========================================  ================================

:class:`FrontendOptions` is their union (multiple inheritance of the
dataclasses), so its fields are flat: the config keys are unchanged
(``[frontend] max_features = 150``, ``--set frontend.max_features=150``), and
an instance *is* each stage's options (``sparse_align(..., options:
AlignOptions)`` accepts it). ``dsnvo config show`` documents every field from
the stage class that declares it (:func:`dsnvo.core.config.field_docs`).

Migration from the single dataclass: only ``frontend.rng_seed`` is gone. The
front end's seed is the caller's (``SemiDirectVO(..., seed=)``; the pipeline
passes ``run.seed``), so a config file that still sets ``frontend.rng_seed``
is rejected as an unknown key: move the value to ``run.seed``.

Defaults follow rpg_svo's ``config.cpp`` / ``DepthFilter::Options`` where SVO
has the parameter, and CNN-SVO (Loo et al., ICRA 2019) for the depth-prior
seed initialisation. Pixel quantities are at pyramid level 0 unless a field
says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from dsnvo.core.errors import ConfigError

from .ba_export import BA_PRIOR_MODES, BAExportOptions
from .depth_correction import CorrectionOptions
from .depth_filter import SEED_RULES, SeedOptions
from .features import FeatureOptions
from .ground_scale import ScaleOptions
from .mapping import KeyframeOptions
from .pose_optimizer import ROBUST_KERNELS, PoseOptions
from .relocalizer import RelocOptions
from .reprojector import ReprojectOptions
from .sparse_align import AlignOptions
from .tracking import QualityOptions
from .two_view import InitOptions

__all__ = [
    "FrontendOptions", "STAGE_OPTIONS", "AlignOptions", "FeatureOptions", "ReprojectOptions", "PoseOptions",
    "KeyframeOptions", "SeedOptions", "QualityOptions", "RelocOptions", "InitOptions", "BAExportOptions", "ScaleOptions",
    "CorrectionOptions",
    "SEED_RULES", "ROBUST_KERNELS", "BA_PRIOR_MODES",
]

#: The stage option classes in the order of :class:`FrontendOptions`' fields.
STAGE_OPTIONS = (AlignOptions, FeatureOptions, ReprojectOptions, PoseOptions, KeyframeOptions, SeedOptions,
                 QualityOptions, RelocOptions, InitOptions, BAExportOptions, ScaleOptions, CorrectionOptions)


# A dataclass collects the fields of its bases from the last base to the first, so the bases are
# listed in reverse to give the field order of STAGE_OPTIONS (alignment first).
@dataclass
class FrontendOptions(CorrectionOptions, ScaleOptions, BAExportOptions, InitOptions, RelocOptions, QualityOptions,
                      SeedOptions, KeyframeOptions, PoseOptions, ReprojectOptions, FeatureOptions, AlignOptions):
    """Every front-end parameter: the union of the per-stage option classes (flat keys).

    The fields and their documentation are those of :data:`STAGE_OPTIONS`; see
    each class for its stage.
    """

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every stage's options, then the constraints between stages; raise :class:`ConfigError`."""
        for stage in STAGE_OPTIONS:
            stage.validate(self)
        if not (1 <= self.corner_n_levels <= self.n_pyr_levels):
            raise ConfigError("frontend.corner_n_levels must be in [1, n_pyr_levels]")

    def stage(self, cls):
        """A standalone copy of one stage's options (e.g. ``o.stage(AlignOptions)``) with this instance's values."""
        return cls(**{f.name: getattr(self, f.name) for f in fields(cls)})

    @classmethod
    def field_names(cls) -> list[str]:
        """Names of every field (the ``frontend.*`` config keys), in order."""
        return [f.name for f in fields(cls)]
