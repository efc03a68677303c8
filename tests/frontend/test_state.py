"""The front end's state machine: the transition table, and real transitions on the synthetic street.

The street (tests/frontend/conftest.py, 640x192, ground-truth depth) is tracked for
40 frames, then black frames (a sensor drop-out) force a loss, then the stream jumps.
"""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.errors import TrackingError
from dsnvo.core.lie import SE3, inverse_matrix
from dsnvo.core.types import DepthMap, Frame, TrackStatus
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.state import TRANSITIONS, Event, StateMachine, VOState, next_state
from dsnvo.frontend.vo import SemiDirectVO


def test_transition_table():
    E, S = Event, VOState
    assert next_state(S.START, E.MAP_STARTED) is S.TRACKING
    assert next_state(S.START, E.NO_MAP) is S.INITIALIZING
    assert next_state(S.START, E.DROPPED) is S.INITIALIZING
    assert next_state(S.TRACKING, E.LOST_KEEP_MAP) is S.RELOCALIZING
    assert next_state(S.RELOCALIZING, E.RELOCALIZED) is S.TRACKING
    assert next_state(S.RELOCALIZING, E.MAP_LOST) is S.INITIALIZING
    assert next_state(S.RELOCALIZING, E.DROPPED) is S.RELOCALIZING
    # tracking events cannot happen without a map: the front end cannot proceed
    for s in (S.START, S.INITIALIZING):
        for e in (E.TRACKED, E.RELOCALIZED, E.LOST_KEEP_MAP, E.MAP_LOST, E.MAP_REPLACED):
            assert (s, e) not in TRANSITIONS
            with pytest.raises(TrackingError, match=f"state {s.name} on event {e.name}"):
                next_state(s, e)
    # with a map, every event has a transition
    for s in (S.TRACKING, S.RELOCALIZING):
        assert all((s, e) in TRANSITIONS for e in Event if e is not E.NO_MAP)


def test_state_machine_counts_frames_lost_with_the_map_kept():
    m = StateMachine()
    for e in (Event.MAP_STARTED, Event.LOST_KEEP_MAP, Event.DROPPED, Event.LOST_KEEP_MAP):
        m.fire(e)
    assert (m.state, m.n_failed) == (VOState.RELOCALIZING, 2)  # a dropped frame neither counts nor resets
    m.fire(Event.RELOCALIZED)
    assert (m.state, m.n_failed, m.has_map) == (VOState.TRACKING, 0, True)
    m.fire(Event.MAP_LOST)
    assert (m.state, m.has_map) == (VOState.INITIALIZING, False)


def _run(street, order):
    """Frames ``order`` (None = a black frame with an all-invalid depth map), with depth.

    Returns (vo, [(gt frame or None, FrameResult, state after the frame, n_maps)])."""
    vo = SemiDirectVO(street.camera, FrontendOptions(grid_size=20))
    out = []
    blank = np.zeros_like(street.images[0])
    for j, i in enumerate(order):
        img = blank if i is None else street.images[i]
        depth = DepthMap(np.zeros_like(street.depths[0]) if i is None else street.depths[i])
        res = vo.process(Frame(j, 0.1 * j, img), depth)
        out.append((i, res, vo.state, vo.n_maps))
    return vo, out


def test_black_frames_then_a_jump_back_relocalize(street):
    """TRACKING -> (2 black frames) RELOCALIZING -> (the view of 2 frames before the loss) RELOCALIZED.

    The pose coasts ahead at constant velocity over the black frames while the camera
    'jumps' back to frame 37: tracking from that prediction fails and relocalisation
    against a recent keyframe (zero-motion prior) recovers it, in the same map.
    """
    order = list(range(40)) + [None, None] + list(range(37, 50))
    vo, out = _run(street, order)
    assert all(r.status.tracked for _, r, _, _ in out[:40])
    assert [(r.status, s) for _, r, s, _ in out[40:42]] == [(TrackStatus.LOST, VOState.RELOCALIZING)] * 2
    assert (out[42][1].status, out[42][2]) == (TrackStatus.RELOCALIZED, VOState.TRACKING)
    assert out[42][3] == 1  # the map was kept
    assert all(r.status.tracked for _, r, _, _ in out[43:])
    # Relocalisation error: the estimated motion from the last frame before the loss (39) to the
    # relocalised frame (37), against the ground truth (1.56 m apart). Measured 0.0070 m and
    # 0.010 deg at bba33df on an Intel Xeon project machine, and 0.0207 m / 0.0245 deg from
    # c4e6637 on on an AMD EPYC one (2026-12-20; the same numpy, OpenCV and numba versions,
    # and swapping each for an older one or disabling their AVX-512 paths did not move it):
    # the relocalised pose depends on the CPU's floating-point detail at the centimetre level.
    # Bounds: 1.5x the larger measurement, rounded up.
    T39, T37 = out[39][1].T_w_c, out[42][1].T_w_c
    D = SE3.from_matrix(inverse_matrix(inverse_matrix(street.poses[39]) @ street.poses[37])
                        @ (inverse_matrix(T39) @ T37))
    assert np.linalg.norm(D.t) < 0.032
    assert np.degrees(D.rotation_angle()) < 0.037
    # the absolute error does not grow across the loss (measured 0.210 m after vs 0.208 m before)
    err = [float(np.linalg.norm(r.T_w_c[:3, 3] - street.poses[i][:3, 3])) for i, r, _, _ in out if i is not None]
    assert err[40] < err[39] + 0.02


def test_more_black_frames_than_reloc_max_frames_start_a_new_map(street):
    """RELOCALIZING for ``reloc_max_frames`` (3) black frames, then the map is retired
    (INITIALIZING: the 4th black frame has no usable depth) and the next frame starts a new map."""
    order = list(range(40)) + [None] * 4 + list(range(44, 50))
    vo, out = _run(street, order)
    states = [s for _, _, s, _ in out[40:45]]
    assert states == [VOState.RELOCALIZING] * 3 + [VOState.INITIALIZING, VOState.TRACKING]
    assert [r.status for _, r, _, _ in out[40:44]] == [TrackStatus.LOST] * 4
    assert out[44][1].status == TrackStatus.NEW_MAP and out[44][3] == 2
    assert all(r.status.tracked for _, r, _, _ in out[45:])
