"""Design maps: sweeps of the cell FEA (or a stand-in) over two cell parameters.

The orchestration layer above ``cellfea`` (the cell FEA) and the curve -> well half of
``fitting``; it imports both explicitly. Modules:

- :mod:`fitting.maps.design_map`: :func:`sweep` (re-exports the two below);
- :mod:`fitting.maps.map_data`: :class:`DesignMap`, :class:`Axis`, save/load, inverse;
- :mod:`fitting.maps.trends`: :func:`map_trends`, the paper's Fig. 2 trends;
- :mod:`fitting.maps.executors`: local processes or threads, Dask; :class:`PointRecord`;
- :mod:`fitting.maps.map_points`: point functions (cell FEA, pin model, analytic family);
- :mod:`fitting.maps.point_cache`: the result cache of map points and cell jobs;
- :mod:`fitting.maps.map_plots`: Fig. 2 style plots.
"""

from fitting.maps.design_map import (
    FIELDS,
    Axis,
    DesignMap,
    InverseMatch,
    PointOutcome,
    axis,
    map_trends,
    sweep,
)
from fitting.maps.executors import (
    DaskExecutor,
    DesignMapError,
    Executor,
    LocalExecutor,
    PointRecord,
    PointStatus,
    make_executor,
)
from fitting.maps.point_cache import CellCache, PointCache, cache_key, code_version

__all__ = [
    "FIELDS",
    "Axis",
    "CellCache",
    "DaskExecutor",
    "DesignMap",
    "DesignMapError",
    "Executor",
    "InverseMatch",
    "LocalExecutor",
    "PointCache",
    "PointOutcome",
    "PointRecord",
    "PointStatus",
    "axis",
    "cache_key",
    "code_version",
    "make_executor",
    "map_trends",
    "sweep",
]
