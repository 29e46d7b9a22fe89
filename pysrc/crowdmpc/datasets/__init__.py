"""ETH/UCY pedestrian trajectories as 8 + 12 step windows (see :func:`load_windows`)."""
from __future__ import annotations

from crowdmpc.datasets.eth_ucy import (
    DATASETS,
    SPLITS,
    TrajectoryWindows,
    load_windows,
    read_split_files,
    shipped_archive,
)
from crowdmpc.datasets.windows import WindowSettings, cut_windows, parse_annotations

__all__ = [
    "DATASETS",
    "SPLITS",
    "TrajectoryWindows",
    "WindowSettings",
    "cut_windows",
    "load_windows",
    "parse_annotations",
    "read_split_files",
    "shipped_archive",
]
