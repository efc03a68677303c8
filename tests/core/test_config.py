from dataclasses import dataclass, field

import pytest

from dsnvo.core import config as C
from dsnvo.core.errors import ConfigError


@dataclass
class Inner:
    """Inner options.

    max_features : Features tracked per frame.
    kernel : robust kernel
    """

    max_features: int = 200
    kernel: str = "tukey"
    ratio: float = 0.5


@dataclass
class Outer:
    """Outer options.

    inner : Inner options.
    """

    inner: Inner = field(default_factory=Inner)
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


def test_none_of_an_optional_number_is_yaml_null():
    """``--set key=null`` clears an optional number; ``key=None`` is an error that says so."""

    @dataclass
    class Opt:
        huber: float | None = 1.345

    assert C.build(Opt, C.parse_overrides(["huber=null"])).huber is None
    assert C.build(Opt, C.parse_overrides(["huber=~"])).huber is None
    with pytest.raises(ConfigError, match=r"huber.*null or ~ for None"):
        C.build(Opt, C.parse_overrides(["huber=None"]))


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


def test_describe_shows_the_docstring_entries():
    text = C.describe(Outer())
    assert "[inner]  # Inner options." in text
    assert "inner.max_features = 200  # Features tracked per frame." in text
    assert "inner.kernel = \"tukey\"  # robust kernel" in text
    assert "inner.ratio = 0.5\n" in text  # undocumented: no comment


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


@dataclass
class Sectioned:
    """Options with section headings between the entries.

    Alignment
    ---------
    levels : pyramid levels,
        coarse to fine.
    lo, hi : shared bounds (px).

    Tracking
    --------
    kernel : robust kernel.
    """

    levels: int = 3
    lo: int = 1
    hi: int = 2
    kernel: str = "tukey"


def test_section_headings_end_an_entry_and_are_not_read():
    assert C.field_docs(Sectioned) == {"levels": "pyramid levels, coarse to fine.", "lo": "shared bounds (px).",
                                       "hi": "shared bounds (px).", "kernel": "robust kernel."}


@dataclass
class OtherConventions:
    """Fields documented in the ways core.config no longer reads."""

    literal: int = 1
    """A string literal after the field."""
    comment: int = 2  # a trailing comment
    #: a Sphinx comment
    sphinx: int = 3
    meta: int = field(default=4, metadata={"doc": "metadata doc"})


def test_one_convention_only_other_documentation_is_undocumented():
    """A string literal after the field, a comment or ``metadata`` does not document a
    field: only ``name : text`` entries of the class docstring do."""
    assert C.field_docs(OtherConventions) == {}
    assert C.describe(OtherConventions()).splitlines() == ["literal = 1", "comment = 2", "sphinx = 3", "meta = 4"]


@dataclass
class Base:
    """Base options.

    a : from the base.
    b : the base's text.
    """

    a: int = 1
    b: int = 2


@dataclass
class Derived(Base):
    """Derived options.

    a : not read (``a`` is declared by ``Base``).
    c : from the derived class.
    """

    c: int = 3


def test_docs_come_from_the_class_that_declares_the_field():
    assert C.field_docs(Derived) == {"a": "from the base.", "b": "the base's text.", "c": "from the derived class."}
