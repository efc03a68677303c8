"""The front end's state machine: every state, event and transition in one place.

SVO's ``FrameHandlerMono`` keeps a stage (first frame, second frame, default,
relocalising) and ``processFrame`` returns an update result; here the stage is
:class:`VOState`, each frame's handler (:mod:`dsnvo.frontend.vo`) reports what
happened as one :class:`Event`, and :data:`TRANSITIONS` alone decides the next
state::

    START --NO_MAP/DROPPED--> INITIALIZING --MAP_STARTED--> TRACKING
    START --MAP_STARTED--> TRACKING
    TRACKING / RELOCALIZING --TRACKED, RELOCALIZED, MAP_REPLACED, MAP_STARTED--> TRACKING
    TRACKING / RELOCALIZING --LOST_KEEP_MAP--> RELOCALIZING
    TRACKING / RELOCALIZING --MAP_LOST--> INITIALIZING

A frame that could not be read (``DROPPED``) leaves every state but START as
it is. The per-frame :class:`~dsnvo.core.types.TrackStatus` written with the
trajectory (INIT, GOOD, WEAK, RELOCALIZED, NEW_MAP, LOST, ...) is the output
of one frame; the state is what the front end does with the next one.
"""

from __future__ import annotations

import enum

from dsnvo.core.errors import TrackingError


class VOState(enum.Enum):
    """What the front end does with the next frame."""

    START = "start"  #: no frame seen yet; a map made now is the run's INIT
    INITIALIZING = "initializing"  #: no map: a depth map or a two-view initialisation is awaited
    TRACKING = "tracking"  #: a map; track frame to frame (a monocular standby initialisation may run alongside)
    RELOCALIZING = "relocalizing"  #: the last frame(s) failed but the map is kept; try to relocalise against it


class Event(enum.Enum):
    """What happened at one frame, as reported by the frame's handler."""

    DROPPED = "dropped"  #: the frame could not be read
    NO_MAP = "no_map"  #: (re)initialisation made no map at this frame
    MAP_STARTED = "map_started"  #: a map was made at this frame (first map, or a new one after a loss)
    TRACKED = "tracked"  #: tracked against the map (GOOD or WEAK)
    RELOCALIZED = "relocalized"  #: tracking failed, relocalisation against a recent keyframe succeeded
    MAP_REPLACED = "map_replaced"  #: monocular standby: a two-view map replaced the weakly tracked one
    LOST_KEEP_MAP = "lost_keep_map"  #: tracking and relocalisation failed; the map is kept for the next frames
    MAP_LOST = "map_lost"  #: tracking and relocalisation failed; the map is retired, a new initialisation starts


_S, _E = VOState, Event
#: ``(state, event) -> next state``; a pair that is not here cannot happen (:class:`TrackingError`).
TRANSITIONS: dict[tuple[VOState, Event], VOState] = {
    (_S.START, _E.DROPPED): _S.INITIALIZING,
    (_S.START, _E.NO_MAP): _S.INITIALIZING,
    (_S.START, _E.MAP_STARTED): _S.TRACKING,
    (_S.INITIALIZING, _E.DROPPED): _S.INITIALIZING,
    (_S.INITIALIZING, _E.NO_MAP): _S.INITIALIZING,
    (_S.INITIALIZING, _E.MAP_STARTED): _S.TRACKING,
    **{(s, e): nxt for s in (_S.TRACKING, _S.RELOCALIZING) for e, nxt in (
        (_E.DROPPED, s),
        (_E.TRACKED, _S.TRACKING),
        (_E.RELOCALIZED, _S.TRACKING),
        (_E.MAP_REPLACED, _S.TRACKING),
        (_E.MAP_STARTED, _S.TRACKING),
        (_E.LOST_KEEP_MAP, _S.RELOCALIZING),
        (_E.MAP_LOST, _S.INITIALIZING),
    )},
}


def next_state(state: VOState, event: Event) -> VOState:
    """The state after ``event`` in ``state``.

    Parameters
    ----------
    state : the current state.
    event : what happened at the frame.

    Returns
    -------
    The next state (:data:`TRANSITIONS`).

    Raises
    ------
    TrackingError
        When the pair has no transition: the front end cannot proceed (an
        internal inconsistency, never a hard frame).
    """
    try:
        return TRANSITIONS[(state, event)]
    except KeyError:
        raise TrackingError(f"front end: no transition from state {state.name} on event {event.name}") from None


class StateMachine:
    """The current :class:`VOState` and the count of consecutive frames lost with the map kept.

    Attributes
    ----------
    state : the current state (START before the first frame).
    n_failed : consecutive ``LOST_KEEP_MAP`` frames (0 unless RELOCALIZING);
        bounded by ``RelocOptions.reloc_max_frames`` in the handler's decision.
    """

    def __init__(self):
        self.state = VOState.START
        self.n_failed = 0

    @property
    def has_map(self) -> bool:
        """True in TRACKING and RELOCALIZING: the next frame is tracked against a map."""
        return self.state in (VOState.TRACKING, VOState.RELOCALIZING)

    def fire(self, event: Event) -> VOState:
        """Apply ``event``: move to the next state and update ``n_failed``; returns the new state."""
        self.state = next_state(self.state, event)
        if event is Event.LOST_KEEP_MAP:
            self.n_failed += 1
        elif event is not Event.DROPPED and event is not Event.NO_MAP:
            self.n_failed = 0
        return self.state
