"""One exception hierarchy for dsnvo.

Every input problem is raised as a subclass of :class:`DsnvoError`; the CLI
catches it once, prints ``dsnvo: error: <message>`` on one line and exits with
the class's ``exit_code``. The codes are documented in the README.
"""

from __future__ import annotations


class DsnvoError(Exception):
    """Base class of every error dsnvo raises on purpose."""

    exit_code = 1


class ConfigError(DsnvoError):
    """Bad command line, configuration file key, type or value."""

    exit_code = 2


class DataError(DsnvoError):
    """A dataset file is missing, empty or malformed (names file and line)."""

    exit_code = 3


class DepthError(DsnvoError):
    """A depth provider, network or checkpoint is unusable."""

    exit_code = 4


class CheckpointError(DepthError):
    """A checkpoint or TorchScript file is corrupt, foreign or incompatible."""


class EvalError(DsnvoError):
    """Evaluation impossible (e.g. no overlap between estimate and ground truth)."""

    exit_code = 5


class TrackingError(DsnvoError):
    """The front end cannot proceed: its state machine got an event with no transition
    from the current state (:func:`dsnvo.frontend.state.next_state`). A hard frame is never
    this error: it is a LOST / NEW_MAP status."""

    exit_code = 6


class BackendError(DsnvoError):
    """Bundle-adjustment problem that is malformed."""

    exit_code = 7


def file_error(path, message: str, line: int | None = None) -> DataError:
    """Build a :class:`DataError` whose text names the file (and line)."""
    where = f"{path}:{line}" if line is not None else f"{path}"
    return DataError(f"{where}: {message}")
