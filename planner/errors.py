"""Errors raised by the planner core.

The tree, so callers can catch as broadly or narrowly as they need::

    FieldError                      anything that prevents a usable field
    ├── InfeasibleFieldError        no outflow speed a > 0 satisfies Eq. 7
    │   └── GoalInsideObstacleError the sink sits inside an expanded obstacle
    ├── SingularPanelMatrixError    P cannot be inverted (coincident panels)
    └── DegenerateGeometryError     start == goal, or a zero-size obstacle

Each error carries the numbers that led to it, so a log line is enough to
reproduce the diagnosis.
"""

from __future__ import annotations


class FieldError(Exception):
    """Base class: the potential field for this configuration is not usable."""


class InfeasibleFieldError(FieldError):
    """No strictly positive outflow coefficient a exists (a_max <= 0).

    Attributes:
        a_max: the computed upper bound of a (Eq. 17 with consistent signs).
        lambda_g: sink strength used.
    """

    def __init__(self, message: str, *, a_max: float, lambda_g: float) -> None:
        super().__init__(message)
        self.a_max = a_max
        self.lambda_g = lambda_g


class GoalInsideObstacleError(InfeasibleFieldError):
    """The goal lies inside an expanded obstacle: no flow can end there while
    leaving every panel."""

    def __init__(self, message: str, *, box_index: int) -> None:
        super().__init__(message, a_max=float("nan"), lambda_g=float("nan"))
        self.box_index = box_index


class SingularPanelMatrixError(FieldError):
    """The influence matrix P is singular or numerically so (coincident or
    overlapping panels)."""

    def __init__(self, message: str, *, rcond: float) -> None:
        super().__init__(message)
        self.rcond = rcond


class DegenerateGeometryError(FieldError, ValueError):
    """Input geometry that has no meaning: coincident start and goal, a box with
    non-positive size, non-finite coordinates."""
