"""dsnvo.eval: trajectory evaluation on evo (ATE, RPE, KITTI t_rel/r_rel, scale drift), plots, tables.

Modules: :mod:`.metrics` (numbers), :mod:`.plots` (matplotlib Agg figures),
:mod:`.tables` (Markdown/CSV/LaTeX like the paper's Table tab:slam),
:mod:`.report` (file-level ``dsnvo eval``). evo and matplotlib are imported
lazily inside the functions that need them.
"""

from .metrics import (  # noqa: F401
    FAILED_BELOW,
    KITTI_LENGTHS,
    align_trajectory,
    associate,
    ate,
    evaluate,
    from_evo,
    kitti_segment_errors,
    rpe,
    scale_drift,
    table_value,
    to_evo,
    tracked_fraction,
)
