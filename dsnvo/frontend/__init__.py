"""dsnvo.frontend: semi-direct tracking and mapping (numpy and OpenCV only; never torch or gtsam).

:class:`FrontEnd` is what the pipeline calls; :func:`make_frontend` builds the
one named by ``run.frontend`` ("semidirect": :class:`~dsnvo.frontend.vo.SemiDirectVO`,
"classical": :class:`~dsnvo.frontend.classical.ClassicalVO`).
"""

from .base import FRONTENDS, FrameResult, FrontEnd
from .factory import make_frontend

__all__ = ["FRONTENDS", "FrameResult", "FrontEnd", "make_frontend"]
