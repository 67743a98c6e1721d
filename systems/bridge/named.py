"""Named python-control state-space systems, continuous or sampled, also without inputs."""

from __future__ import annotations

import numpy as np

__all__ = ["state_space"]


def state_space(
    A, B, C, D, *, states: list[str], inputs: list[str], outputs: list[str], name: str | None = None, dt: float = 0
):
    """``control.ss`` with names (``dt = 0`` continuous, else the sample period), also without inputs.

    python-control 0.10.2 collapses a ``(1, 0)`` matrix to ``(0, 0)`` and then
    rejects a one-state or one-output system without inputs; such a system is
    built with a dummy input that is then removed.
    """
    import control

    kw = {"dt": dt} if name is None else {"name": name, "dt": dt}
    if B.shape[1] or (A.shape[0] != 1 and C.shape[0] != 1):
        return control.ss(A, B, C, D, states=states, inputs=inputs, outputs=outputs, **kw)
    sys = control.ss(
        A, np.zeros((A.shape[0], 1)), C, np.zeros((C.shape[0], 1)), states=states, inputs=["_"], outputs=outputs, **kw
    )
    sys.B, sys.D = np.zeros((A.shape[0], 0)), np.zeros((C.shape[0], 0))
    sys.ninputs, sys.input_index = 0, {}
    return sys
