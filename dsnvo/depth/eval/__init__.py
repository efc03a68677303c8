"""Depth evaluation: the metrics (:mod:`.metrics`, numpy only), ``dsnvo depth-eval``
(:mod:`.evaluate`) and sparse reference depth from ground-truth poses (:mod:`.pose_depth`)."""
