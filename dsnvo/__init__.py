"""dsnvo: monocular semi-direct visual odometry with a learned depth prior.

Implements the DSN depth network of Mendes et al. and a CNN-SVO style front end
whose depth-filter seeds start from the predicted depth, with GTSAM bundle
adjustment and evo-based evaluation.
"""

__version__ = "0.1.0"
