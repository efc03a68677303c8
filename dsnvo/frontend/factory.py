"""``make_frontend``: the front end named by ``run.frontend``.

It lives apart from :mod:`.base` (the protocol both front ends implement), which therefore
imports neither of them.
"""

from __future__ import annotations

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError

from .base import FRONTENDS, FrontEnd
from .classical import ClassicalVO
from .vo import SemiDirectVO


def make_frontend(name: str, camera: PinholeCamera, options=None, *, seed: int = 0) -> FrontEnd:
    """The front end named by ``run.frontend``.

    Parameters
    ----------
    name : "semidirect" (:class:`~dsnvo.frontend.vo.SemiDirectVO`) or "classical"
        (:class:`~dsnvo.frontend.classical.ClassicalVO`).
    camera : the camera of the sequence.
    options : the ``frontend`` section (:class:`~dsnvo.frontend.options.FrontendOptions`)
        for "semidirect"; the baseline has its own defaults and ignores it.
    seed : the run seed (``run.seed``): the only seed of the front end's random choices.

    Raises
    ------
    ConfigError
        For an unknown name.
    """
    if name == "semidirect":
        return SemiDirectVO(camera, options, seed=seed)
    if name == "classical":
        return ClassicalVO(camera, seed=seed)
    raise ConfigError(f"config key 'run.frontend': {name!r} is not one of {', '.join(FRONTENDS)}")
