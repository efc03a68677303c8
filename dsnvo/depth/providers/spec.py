"""The ``--depth`` grammar, parsed once: :class:`DepthSpec`.

A spec is ``KIND[:ARG][,KEY=VALUE...]`` (the kinds and their options are in
:mod:`dsnvo.depth.providers`): ``dsn:/x/model.pt,engine=torch,zoom=1.4``,
``python:mypkg.depth:Net,size=640``, ``stereo,corners=0``, or the name of a provider an
installed package registers. The factory builds providers from it, the pipeline asks it what
the provider needs (right images, LiDAR) and what it is (a network, a metric sensor), and run
folders are named by its :attr:`~DepthSpec.label`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from dsnvo.core.errors import ConfigError

from .base import METRIC_SENSOR_KINDS, NETWORK_KINDS, PROVIDER_KINDS, PROVIDER_NAMES

__all__ = ["DepthSpec"]


@dataclass(frozen=True)
class DepthSpec:
    """One parsed provider spec.

    Attributes
    ----------
    text : the spec as written.
    kind : one of :data:`~.base.PROVIDER_KINDS` (``python`` for a registered name).
    arg : what follows ``KIND:`` (a checkpoint, file, folder or ``MODULE:CALLABLE``), "" without.
    options : the ``KEY=VALUE`` parts, in order.
    registered : the registered provider's name (kind ``python``), else "".
    """

    text: str
    kind: str
    arg: str
    options: tuple[tuple[str, str], ...]
    registered: str = ""

    @classmethod
    def parse(cls, text: str) -> "DepthSpec":
        """Parse ``text``; :class:`ConfigError` for an unknown kind or an option that is not ``KEY=VALUE``."""
        text = (text or "").strip()
        head, _, rest = text.partition(",")
        kind, _, arg = head.partition(":")
        registered = ""
        if kind not in PROVIDER_KINDS:
            from .plugin import registered_providers

            named = registered_providers()
            if kind not in named or arg:
                raise ConfigError(f"unknown depth provider {text!r}; valid: {', '.join(list(PROVIDER_NAMES) + sorted(named))}")
            kind, registered = "python", kind
        opts = []
        for p in (x for x in rest.split(",") if x) if rest else ():
            k, eq, v = p.partition("=")
            if not eq or not k:
                raise ConfigError(f"depth provider {text!r}: option {p!r} must be KEY=VALUE")
            opts.append((k, v))
        return cls(text, kind, arg, tuple(opts), registered)

    @property
    def opts(self) -> dict[str, str]:
        """The options as a dict (a repeated key: the last value)."""
        return dict(self.options)

    def checked(self, allowed: set[str]) -> dict[str, str]:
        """:attr:`opts`, after a :class:`ConfigError` naming the first option not in ``allowed``."""
        for k, _ in self.options:
            if k not in allowed:
                valid = ", ".join(sorted(allowed)) if allowed else "none"
                raise ConfigError(f"depth provider {self.text!r}: unknown option {k!r}; valid: {valid}")
        return self.opts

    @property
    def label(self) -> str:
        """File-system friendly short name (run folders): ``dsn:/x/m.pt`` -> ``dsn-m``,
        ``dsn,adapt=1`` -> ``dsn-adapt_1``."""
        head, _, opts = self.text.partition(",")
        kind, _, arg = head.partition(":")
        label = kind if not arg else f"{kind}-{Path(arg).stem or 'x'}"
        if opts:
            label += "-" + opts.replace("=", "_").replace(",", "-")
        return re.sub(r"[^A-Za-z0-9_.-]", "_", label)

    @property
    def is_network(self) -> bool:
        """A network's estimate (:data:`~.base.NETWORK_KINDS`), not a sensor's measurement."""
        return self.kind in NETWORK_KINDS

    @property
    def is_metric_sensor(self) -> bool:
        """Measured metres (:data:`~.base.METRIC_SENSOR_KINDS`: stereo, gt, lidar)."""
        return self.kind in METRIC_SENSOR_KINDS

    @property
    def needs_right(self) -> bool:
        """The right images are read: stereo matching, or a stereo scale reference (``ref=stereo``,
        Monodepth2's ``scale=stereo``)."""
        o = self.opts
        return self.kind == "stereo" or o.get("ref") == "stereo" or (self.kind == "monodepth2"
                                                                      and o.get("scale") == "stereo")

    @property
    def needs_lidar(self) -> bool:
        """A raw drive's LiDAR is read (``gt`` and ``lidar``)."""
        return self.kind in ("gt", "lidar")
