import os
import pickle

import numpy as np
import pytest

from dsnvo.core.errors import DataError
from dsnvo.core.lie import SE3
from dsnvo.core.snapshot import load_snapshot, save_snapshot


def test_round_trip_of_dsnvo_and_numpy_state(tmp_path):
    state = {"T": SE3.exp(np.arange(6) * 0.1), "a": np.arange(12.0).reshape(3, 4), "ids": [1, 2], "s": {3}}
    p = tmp_path / "s.pkl"
    save_snapshot(p, state)
    back = load_snapshot(p)
    assert back["T"].allclose(state["T"]) and np.array_equal(back["a"], state["a"]) and back["s"] == {3}


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_foreign_globals_are_refused(tmp_path):
    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(DataError, match="not a valid dsnvo resume snapshot"):
        load_snapshot(p)


def test_corrupt_and_missing_snapshots_are_data_errors(tmp_path):
    p = tmp_path / "bad.pkl"
    p.write_bytes(b"\x80\x05garbage")
    with pytest.raises(DataError, match="bad.pkl"):
        load_snapshot(p)
    with pytest.raises(DataError, match="not found"):
        load_snapshot(tmp_path / "none.pkl")
