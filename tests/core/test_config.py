from dataclasses import dataclass, field

import pytest

from dsnvo.core import config as C
from dsnvo.core.errors import ConfigError


@dataclass
class Inner:
    max_features: int = 200
    """Features tracked per frame."""
    kernel: str = "tukey"  # robust kernel
    ratio: float = 0.5


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    """Inner options."""
    name: str = "x"
    enabled: bool = True
    levels: tuple[int, int] = (4, 2)
    path: str | None = None


def test_build_from_nested_dict_with_type_coercion():
    o = C.build(Outer, {"inner": {"max_features": "150", "ratio": 1}, "enabled": "false", "levels": [3, 1]})
    assert o.inner.max_features == 150 and o.inner.ratio == 1.0
    assert o.enabled is False and o.levels == (3, 1)


def test_unknown_key_is_an_error_naming_the_key():
    with pytest.raises(ConfigError, match="inner.max_feature"):
        C.build(Outer, {"inner": {"max_feature": 3}})


def test_wrong_type_is_an_error_naming_the_key():
    with pytest.raises(ConfigError, match="inner.max_features"):
        C.build(Outer, {"inner": {"max_features": "many"}})
    with pytest.raises(ConfigError, match="enabled"):
        C.build(Outer, {"enabled": "perhaps"})


def test_overrides_parse_yaml_scalars_and_reject_garbage():
    assert C.parse_overrides(["inner.max_features=150", "name=abc"]) == {"inner": {"max_features": 150}, "name": "abc"}
    with pytest.raises(ConfigError):
        C.parse_overrides(["novalue"])
    with pytest.raises(ConfigError):
        C.parse_overrides([".x=1"])


def test_toml_and_yaml_files_round_trip(tmp_path):
    o = C.build(Outer, {"inner": {"max_features": 99}, "path": "a/b"})
    p = tmp_path / "c.toml"
    p.write_text(C.dump_toml(o))
    assert C.resolve(Outer, p) == o
    y = tmp_path / "c.yaml"
    y.write_text("inner:\n  kernel: huber\nname: yy\n")
    r = C.resolve(Outer, y, ["inner.ratio=0.25"])
    assert (r.inner.kernel, r.name, r.inner.ratio) == ("huber", "yy", 0.25)
    bad = tmp_path / "bad.yaml"
    bad.write_text("inner: [1, 2\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        C.resolve(Outer, bad)


def test_describe_shows_docs_from_strings_and_comments():
    text = C.describe(Outer())
    assert "inner.max_features = 200  # Features tracked per frame." in text
    assert "inner.kernel = \"tukey\"  # robust kernel" in text


@dataclass
class Documented:
    """Options.

    alpha : first option, in metres
        continued here.
    beta, gamma : shared text.
    """

    alpha: float = 1.0
    beta: int = 2
    gamma: int = 3


def test_docs_from_numpy_style_class_docstring():
    d = C.field_docs(Documented)
    assert d["alpha"] == "first option, in metres continued here."
    assert d["beta"] == d["gamma"] == "shared text."
