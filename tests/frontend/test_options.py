"""Front-end options: per-stage dataclasses composed into FrontendOptions with the old flat keys;
the FrontEnd protocol and its factory; the front end's seed comes from the caller only."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dsnvo.core import config as cfgmod
from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.frontend import FrontEnd, make_frontend
from dsnvo.frontend.classical import ClassicalVO
from dsnvo.frontend.options import STAGE_OPTIONS, AlignOptions, FrontendOptions, SeedOptions
from dsnvo.frontend.vo import SemiDirectVO


@dataclasses.dataclass
class _Root:
    frontend: FrontendOptions = dataclasses.field(default_factory=FrontendOptions)


def test_stage_classes_partition_the_flat_fields():
    names = [f.name for s in STAGE_OPTIONS for f in dataclasses.fields(s)]
    assert len(names) == len(set(names))  # each field belongs to one stage
    assert names == FrontendOptions.field_names()
    o = FrontendOptions(align_max_iter=7, seed_rule="provider")
    assert isinstance(o, AlignOptions) and isinstance(o, SeedOptions)
    assert o.stage(AlignOptions) == AlignOptions(align_max_iter=7)
    assert "rng_seed" not in names  # the seed is the caller's (run.seed), not an option


def test_every_field_is_documented_for_config_show():
    docs = cfgmod.field_docs(FrontendOptions)
    missing = [n for n in FrontendOptions.field_names() if not docs.get(n)]
    assert not missing
    text = cfgmod.describe(_Root())
    assert "frontend.max_features = 200  # maximum number of matched features per frame." in text
    assert "frontend.seed_rule = " in text and "CNN-SVO" in text


def test_old_flat_keys_still_work_from_set_and_toml(tmp_path):
    over = ["frontend.max_features=150", "frontend.align_max_level=3", "frontend.seed_rule=provider",
            "frontend.kf_window=7", "frontend.init_min_disparity=12.5", "frontend.ba_prior_mode=point"]
    cfg = cfgmod.resolve(_Root, overrides=over)
    f = cfg.frontend
    assert (f.max_features, f.align_max_level, f.seed_rule, f.kf_window, f.init_min_disparity, f.ba_prior_mode) == \
        (150, 3, "provider", 7, 12.5, "point")
    p = tmp_path / "c.toml"
    p.write_text("[frontend]\nquality_min_good = 40\ncorner_score = \"shi_tomasi\"\n")
    f = cfgmod.resolve(_Root, file=p).frontend
    assert (f.quality_min_good, f.corner_score) == (40, "shi_tomasi")
    # a resolved tree round-trips through TOML with the same flat keys
    p.write_text(cfgmod.dump_toml(cfg))
    assert cfgmod.resolve(_Root, file=p) == cfg
    # validation still spans stages
    with pytest.raises(ConfigError, match="corner_n_levels"):
        cfgmod.resolve(_Root, overrides=["frontend.n_pyr_levels=2", "frontend.align_max_level=1", "frontend.align_min_level=1",
                                         "frontend.corner_n_levels=3"])
    with pytest.raises(ConfigError, match="unknown config key 'frontend.rng_seed'"):
        cfgmod.resolve(_Root, overrides=["frontend.rng_seed=3"])


def test_presets_are_data_files_and_apply_every_key():
    """`--preset` layers are dsnvo/configs/*.toml; `paper` is an alias of `cnn-svo`; every key
    of the layer lands in the resolved configuration; an unknown preset is a ConfigError."""
    from dsnvo.pipeline import PipelineOptions, build_config, preset_layer, presets

    known = presets()
    assert known["paper"] == known["cnn-svo"] and known["cnn-svo"].suffix == ".toml"
    layer = preset_layer("paper")
    assert "aliases" not in layer
    cfg = build_config(preset="cnn-svo")
    for k, v in layer["frontend"].items():
        assert getattr(cfg.frontend, k) == v, k
    assert cfg.backend.window == 5 and cfg.backend.depth_priors is False and cfg.backend.ba.max_iterations == 10
    assert cfgmod.build(PipelineOptions, layer).frontend.first_map == "depth"
    with pytest.raises(ConfigError, match="unknown preset"):
        build_config(preset="nope")


def test_make_frontend_and_the_protocol():
    cam = PinholeCamera(100.0, 100.0, 64.0, 48.0, 128, 96)
    vo = make_frontend("semidirect", cam, FrontendOptions(grid_size=20), seed=7)
    assert isinstance(vo, SemiDirectVO) and isinstance(vo, FrontEnd) and vo.lazy_depth
    assert vo.initialiser.two_view.seed == 7 and vo.o.grid_size == 20
    base = make_frontend("classical", cam, seed=7)
    assert isinstance(base, ClassicalVO) and isinstance(base, FrontEnd) and not base.lazy_depth
    with pytest.raises(ConfigError, match="run.frontend"):
        make_frontend("orb", cam)


def test_the_callers_seed_reaches_the_two_view_initialisation(street):
    """Without depth the seed orders RANSAC's correspondences: another seed gives another
    trajectory, the same seed the same bytes, at the front end."""
    from dsnvo.core.types import Frame

    def poses(seed):
        vo = SemiDirectVO(street.camera, FrontendOptions(grid_size=20), seed=seed)
        return np.stack([vo.process(Frame(i, 0.1 * i, street.images[i]), None).T_w_c for i in range(30)])

    a, b, c = poses(0), poses(0), poses(5)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
