"""The python-control bridge: diagrams as python-control systems, linearized and averaged.

``to_control(diagram)`` maps every leaf block to a python-control system built
from its own kernels (``control.StateSpace`` for linear blocks, ``control.nlsys``
otherwise) and every diagram to ``control.interconnect``, with the same names:
``"ball.q"`` addresses the same signal in both worlds, and the exported
system's inputs and outputs are the diagram's exposed ports. ``linearize``
returns the exact interconnection of the blocks' Jacobians as a named
``control.StateSpace``; with ``averaged=True`` it linearizes the first-harmonic
averaged model (``systems.bridge.averaging``) about the periodic orbit. See
``docs/linearization.md``.
"""

from .errors import ApproximationWarning, LinearizationError, OperatingPointWarning, TimePeriodicWarning
from .export import initial_state, to_control
from .linearization import OperatingPoint, linearize, operating_point
from .loops import Margins, delay_margin, loop_transfer, margins

__all__ = [
    "to_control",
    "linearize",
    "operating_point",
    "initial_state",
    "OperatingPoint",
    "loop_transfer",
    "margins",
    "delay_margin",
    "Margins",
    "ApproximationWarning",
    "LinearizationError",
    "OperatingPointWarning",
    "TimePeriodicWarning",
]
