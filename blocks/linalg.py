"""Small in-place linear algebra for kernels.

In Python they call numpy; under numba they are plain loops, because the
compiled step loop must not allocate and numba's ``@`` returns a new array.
"""

from __future__ import annotations

import numpy as np
from numba.extending import overload, register_jitable

from .base import Param, param_index


def matvec_add(M, v, out):
    """``out += M @ v``."""
    out += M @ v


@overload(matvec_add, jit_options={"inline": "always"})
def _matvec_add_jit(M, v, out):
    def impl(M, v, out):
        for i in range(M.shape[0]):
            acc = 0.0
            for j in range(M.shape[1]):
                acc += M[i, j] * v[j]
            out[i] += acc

    return impl


def copy_into(out, src, offset=0):
    """``out[:] = src[offset : offset + out.size]``.

    numpy slicing in Python; an element loop under numba, where a slice view
    costs a reference-count pair on every call of the compiled step loop.
    """
    out[:] = src[offset : offset + out.size]


@overload(copy_into, jit_options={"inline": "always"})
def _copy_into_jit(out, src, offset=0):
    def impl(out, src, offset=0):
        for i in range(out.size):
            out[i] = src[offset + i]

    return impl


def fill(out, value):
    """``out[:] = value`` (an element loop under numba, as for :func:`copy_into`)."""
    out[:] = value


@overload(fill, jit_options={"inline": "always"})
def _fill_jit(out, value):
    def impl(out, value):
        for i in range(out.size):
            out[i] = value

    return impl


#: The parameters of a state-space block (:func:`pack_ss`): the sizes, then ``A``, ``B``, ``C``, ``D``
#: row-major; the offsets of ``B``, ``C``, ``D`` follow from the sizes (:func:`unpack_ss`).
SS_INDEX = param_index("StateSpace", "n", "m", "r", ("A", None))


@register_jitable
def unpack_ss(p):
    """Split ``p = [n, m, r, A, B, C, D]`` (:data:`SS_INDEX`) into the four matrices (views)."""
    n, m, r = int(p[SS_INDEX.n]), int(p[SS_INDEX.m]), int(p[SS_INDEX.r])
    o = SS_INDEX.A
    A = p[o : o + n * n].reshape(n, n)
    o += n * n
    B = p[o : o + n * m].reshape(n, m)
    o += n * m
    C = p[o : o + r * n].reshape(r, n)
    o += r * n
    D = p[o : o + r * m].reshape(r, m)
    return A, B, C, D


def pack_ss(A, B, C, D) -> dict:
    """The parameters ``n, m, r, A, B, C, D`` of a state-space block whose feedthrough is ``D != 0``.

    The sizes are structural, and so is a zero ``D``: the block is built
    without direct feedthrough, and the execution order relies on it.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    n, m, r = A.shape[0], B.shape[1], C.shape[0]
    size = "a state-space dimension"
    zero_d = "a nonzero D, which adds direct feedthrough to a block built without it (execution order)"
    return {
        "n": Param(n, structural=size),
        "m": Param(m, structural=size),
        "r": Param(r, structural=size),
        "A": A,
        "B": B,
        "C": C,
        "D": Param(D, structural=None if np.any(D != 0) else zero_d),
    }


def ss_output(t, x, u, p, y):
    """Kernel ``y = C x + D u`` of a state-space block packed by :func:`pack_ss`."""
    A, B, C, D = unpack_ss(p)
    fill(y, 0.0)
    matvec_add(C, x, y)
    matvec_add(D, u, y)


def ss_state(t, x, u, p, out):
    """Kernel ``out = A x + B u``: the derivative of ``LTI``, the next state of ``DiscreteLTI``."""
    A, B, C, D = unpack_ss(p)
    fill(out, 0.0)
    matvec_add(A, x, out)
    matvec_add(B, u, out)
