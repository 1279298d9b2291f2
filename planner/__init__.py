"""panelnav planner core: the paper's panel-method potential field (Sec. 2–3).

Pure: numpy arrays and dataclasses in, numpy arrays and dataclasses out; no
I/O and no bus. Start with :class:`PotentialField`::

    from planner import Box, FieldParams, PotentialField
    field = PotentialField.solve([Box((0, -800), (200, 200), 300)],
                                 start=(0, 0, 180), goal=(0, -2000, 150),
                                 params=FieldParams())
    u = field.velocity([(0, 0, 180)])

A planner that re-solves (another α, a changed map) passes one
:class:`PanelMatrixCache` to every solve (``cache=``): P and its
factorisation are reused, only new boxes' rows and columns computed.
"""

from planner.errors import (
    DegenerateGeometryError,
    FieldError,
    GoalInsideObstacleError,
    InfeasibleFieldError,
    SingularPanelMatrixError,
)
from planner.field import FieldParams, PotentialField
from planner.obstacles import Box
from planner.panel_cache import PanelMatrixCache
from planner.panels import Panels

__all__ = [
    "Box",
    "DegenerateGeometryError",
    "FieldError",
    "FieldParams",
    "GoalInsideObstacleError",
    "InfeasibleFieldError",
    "PanelMatrixCache",
    "Panels",
    "PotentialField",
    "SingularPanelMatrixError",
]
