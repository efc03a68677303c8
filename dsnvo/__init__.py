"""dsnvo: monocular semi-direct visual odometry with a learned depth prior.

Implements the DSN depth network of Mendes et al. and a CNN-SVO style front end
whose depth-filter seeds start from the predicted depth, with GTSAM bundle
adjustment and evo-based evaluation.
"""

__version__ = "0.1.0"

__all__ = ["VO", "TrackResult", "__version__"]


def __getattr__(name):
    # the streaming API (dsnvo.api) imports the front end and torch: only when it is asked for
    if name in ("VO", "TrackResult"):
        from dsnvo import api

        return getattr(api, name)
    raise AttributeError(f"module 'dsnvo' has no attribute {name!r}")
