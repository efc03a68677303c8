"""Typed configuration trees built from dataclasses.

Each component keeps its options in a small dataclass next to its code; the
pipeline composes them into one tree. This module loads such a tree from TOML
or YAML, applies ``--set a.b=value`` overrides, checks every key and type, and
prints the resolved tree with each field's documentation. Nothing is global.

A field is documented in one way only: a numpy-style ``name : text`` (or
``a, b : text``) entry of the docstring of the dataclass that declares it
(:func:`field_docs`).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
import types
import typing
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from .errors import ConfigError


# ----------------------------------------------------------------------------- docs
#: A field entry of a class docstring: ``name : text`` or ``a, b : text`` at the docstring's
#: left margin, the text starting on the same line (continuation lines indented).
_ENTRY = re.compile(r"^([A-Za-z_]\w*(?:\s*,\s*[A-Za-z_]\w*)*)\s+:\s+(\S.*)$")


def field_docs(cls) -> dict[str, str]:
    """Field name -> one-line documentation, from the class docstrings.

    The one convention: each field is documented by a numpy-style entry of the
    docstring of the dataclass that declares it, ``name : text`` (or
    ``a, b : text`` for several fields that share the text), the text starting
    on the entry's line and continued on more deeply indented lines; a section
    heading underlined with dashes may stand between entries. Nothing else is
    read: a string literal after a field, a comment, or ``field(metadata=...)``
    leaves the field undocumented.

    A dataclass composed from other dataclasses by inheritance (e.g. the front
    end's ``FrontendOptions``, the union of its per-stage option classes) gets
    the documentation of each field from the class that declares it; a
    subclass's own entry for a field wins.

    Parameters
    ----------
    cls : type
        A dataclass.

    Returns
    -------
    dict of str to str
        Documented field names (of ``cls`` and its dataclass bases) mapped to
        their text, whitespace collapsed to single spaces.
    """
    docs: dict[str, str] = {}
    for base in reversed(cls.__mro__):
        if dataclasses.is_dataclass(base):
            docs.update(_own_field_docs(base))
    return docs


def _own_field_docs(cls) -> dict[str, str]:
    """Entries of ``cls``'s own docstring for the fields it declares (not inherited text)."""
    own = set(cls.__dict__.get("__annotations__", {})) & {f.name for f in dataclasses.fields(cls)}
    entries = _docstring_entries(cls.__dict__.get("__doc__") or "")
    return {name: text for name, text in entries.items() if name in own}


def _docstring_entries(doc: str) -> dict[str, str]:
    """``name : text`` / ``a, b : text`` entries of a docstring (see :func:`field_docs`)."""
    out: dict[str, str] = {}
    names: list[str] = []
    text: list[str] = []

    def flush():
        if names:
            joined = " ".join(" ".join(text).split())
            for n in names:
                out.setdefault(n, joined)

    for line in inspect.cleandoc(doc).splitlines():
        m = _ENTRY.match(line)
        if m:
            flush()
            names = [n.strip() for n in m.group(1).split(",")]
            text = [m.group(2)]
        elif names and line[:1] in (" ", "\t") and line.strip():
            text.append(line.strip())
        else:  # a blank line, prose, a section heading or its underline ends an entry
            flush()
            names, text = [], []
    flush()
    return out


# ----------------------------------------------------------------------------- typing
def _resolved_hints(cls) -> dict[str, Any]:
    try:
        return get_type_hints(cls)
    except Exception:  # pragma: no cover - forward refs we cannot resolve
        return {f.name: f.type for f in dataclasses.fields(cls)}


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check/convert ``value`` to type ``tp``; raise ConfigError naming ``key``."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except ConfigError as e:
                errors.append(str(e))
        hint = " (null or ~ for None)" if type(None) in args and value in ("None", "none") else ""
        raise ConfigError(f"config key '{key}': {value!r} does not fit {tp}{hint}")
    if origin is typing.Literal:
        if value not in get_args(tp):
            raise ConfigError(f"config key '{key}': {value!r} is not one of {list(get_args(tp))}")
        return value
    if origin in (tuple, list):
        if isinstance(value, str):
            value = [v.strip() for v in value.strip("[]()").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key '{key}': expected a list, got {value!r}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"config key '{key}': expected {len(args)} values, got {len(value)}")
            return tuple(_coerce(v, a, key) for v, a in zip(value, args))
        inner = args[0] if args else Any
        out = [_coerce(v, inner, key) for v in value]
        return tuple(out) if origin is tuple else out
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{key}': expected a table, got {value!r}")
        return build(tp, value, prefix=key)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
            return value.lower() in ("true", "1", "yes", "on")
        raise ConfigError(f"config key '{key}': expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"config key '{key}': expected an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                pass
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"config key '{key}': expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"config key '{key}': expected a number, got {value!r}")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        raise ConfigError(f"config key '{key}': expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        raise ConfigError(f"config key '{key}': expected a string, got {value!r}")
    return value


def build(cls, data: dict | None = None, prefix: str = ""):
    """Instantiate dataclass ``cls`` from a nested dict, checking keys and types."""
    data = dict(data or {})
    hints = _resolved_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in names:
            full = f"{prefix}.{k}" if prefix else k
            raise ConfigError(f"unknown config key '{full}' (known under '{prefix or '<root>'}': {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _coerce(data[f.name], hints.get(f.name, Any), f"{prefix}.{f.name}" if prefix else f.name)
    return cls(**kwargs)


def to_dict(obj) -> dict:
    """Dataclass tree -> plain dict (tuples become lists)."""

    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        return v

    return conv(obj)


def merge(base: dict, over: dict) -> dict:
    """Recursive merge of nested dicts: ``over`` wins; tables present in both are merged key by key.

    Parameters
    ----------
    base, over : dict
        Nested config dicts; neither is modified.

    Returns
    -------
    dict
        A new dict (nested tables of ``base`` that ``over`` touches are copied).
    """
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


# ----------------------------------------------------------------------------- files
def load_file(path: str | Path) -> dict:
    """Read a TOML (``.toml``) or YAML (``.yaml``/``.yml``) file safely."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    text = path.read_text()
    if path.suffix == ".toml":
        try:
            import tomllib
        except ModuleNotFoundError:  # pragma: no cover - Python 3.10
            import tomli as tomllib  # type: ignore[no-redef]
        try:
            data = tomllib.loads(text)
        except Exception as e:
            raise ConfigError(f"{path}: invalid TOML: {str(e).splitlines()[0]}") from None
    elif path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: invalid YAML: {str(e).splitlines()[0]}") from None
    elif path.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"{path}: invalid JSON: {e}") from None
    else:
        raise ConfigError(f"{path}: config must be .toml, .yaml/.yml or .json")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a table of sections")
    return data


def parse_overrides(items: list[str]) -> dict:
    """``["frontend.max_features=150", ...]`` -> nested dict (values parsed as YAML scalars)."""
    import yaml

    out: dict = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or any(not p for p in key.split(".")):
            raise ConfigError(f"--set: bad key {key!r}")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set: {key!r} conflicts with another override")
        node[parts[-1]] = value
    return out


def resolve(cls, file: str | Path | None = None, overrides: list[str] | None = None, extra: dict | None = None):
    """Defaults <- file <- ``extra`` (e.g. CLI flags) <- ``--set`` overrides."""
    data: dict = {}
    if file:
        data = merge(data, load_file(file))
    if extra:
        data = merge(data, extra)
    data = merge(data, parse_overrides(overrides or []))
    return build(cls, data)


def dump_toml(obj) -> str:
    """Resolved tree as TOML text (round-trips through :func:`load_file`)."""

    def scalar(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if v is None:
            return '""'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        return json.dumps(str(v))

    lines: list[str] = []

    def emit(d: dict, path: str):
        simple = {k: v for k, v in d.items() if not isinstance(v, dict)}
        nested = {k: v for k, v in d.items() if isinstance(v, dict)}
        if path and simple:
            lines.append(f"[{path}]")
        for k, v in simple.items():
            if v is None:
                continue  # None means "unset": omit, so the default applies on reload
            lines.append(f"{k} = {scalar(v)}")
        if simple:
            lines.append("")
        for k, v in nested.items():
            emit(v, f"{path}.{k}" if path else k)

    emit(to_dict(obj), "")
    return "\n".join(lines).rstrip() + "\n"


def describe(obj, prefix: str = "") -> str:
    """Human-readable resolved tree: ``key = value  # doc`` per field."""
    rows: list[str] = []
    docs = field_docs(type(obj))
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(v):
            rows.append(f"[{key}]" + (f"  # {docs[f.name]}" if f.name in docs else ""))
            rows.append(describe(v, key + "."))
        else:
            doc = docs.get(f.name, "")
            rows.append(f"{key} = {json.dumps(to_dict(v) if dataclasses.is_dataclass(v) else (list(v) if isinstance(v, tuple) else v))}" + (f"  # {doc}" if doc else ""))
    return "\n".join(rows)


def _type_name(tp: Any) -> str:
    """A field type as the reference page shows it (``int``, ``float | None``, ``tuple[int, ...]``)."""
    if isinstance(tp, type) and not get_args(tp):
        return tp.__name__
    return re.sub(r"\b(typing|builtins|pathlib)\.", "", str(tp)).replace("NoneType", "None")


def reference(obj, title: str = "Configuration reference", intro: str = "") -> str:
    """The Markdown reference of a configuration tree: one table per section with every key,
    its type, its default (the value in ``obj``) and its documentation (:func:`field_docs`).

    Sections follow the nesting of the dataclasses (``[frontend]``, ``[backend.ba]``, ...);
    keys are written as ``--set`` takes them.
    """
    out = [f"# {title}", ""]
    if intro:
        out += [intro.strip(), ""]

    def declaring(cls, name: str):
        for base in cls.__mro__:
            if dataclasses.is_dataclass(base) and name in base.__dict__.get("__annotations__", {}):
                return base
        return cls

    def section(o, prefix: str, heading: str, doc: str) -> None:
        docs = field_docs(type(o))
        hints = _resolved_hints(type(o))
        groups: dict[type, list[str]] = {}
        subs = []
        for f in dataclasses.fields(o):
            v = getattr(o, f.name)
            if dataclasses.is_dataclass(v):
                subs.append((v, f"{prefix}{f.name}.", f"{prefix}{f.name}", docs.get(f.name, "")))
                continue
            val = list(v) if isinstance(v, tuple) else v
            text = docs.get(f.name, "").replace("|", "\\|")
            groups.setdefault(declaring(type(o), f.name), []).append(
                f"| `{prefix}{f.name}` | `{_type_name(hints.get(f.name, f.type))}` | `{json.dumps(val)}` | {text} |")
        if groups:
            out.extend([f"## `[{heading}]`", ""] + ([doc, ""] if doc else []))
        for cls, rows in groups.items():
            if len(groups) > 1:  # a section composed of per-stage option classes: one table per stage
                first = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ")
                out.extend([f"### {cls.__name__} (`{cls.__module__}`)", ""] + ([first, ""] if first else []))
            out.extend(["| key | type | default | meaning |", "|---|---|---|---|"] + rows + [""])
        for sub in subs:
            section(*sub)

    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            section(v, f"{f.name}.", f.name, field_docs(type(obj)).get(f.name, ""))
    return "\n".join(out).rstrip() + "\n"

