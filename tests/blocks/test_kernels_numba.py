"""Every compilable block's kernels compile with numba and compute what the Python kernels compute.

Block classes are discovered from ``blocks.__all__``; each needs a small instance in ``EXAMPLES``.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest

import blocks
import blocks.maglev
from blocks import (
    Block,
)
from blocks.catalogue import EXAMPLES as GENERIC
from blocks.maglev import (
    SIMULATION_PARAMS,
    KalmanObserver,
)
from blocks.maglev.catalogue import EXAMPLES as PAPER

KERNELS = ("output", "derivative", "update", "guard")


# a small instance of every block class (the catalogue's, which the documentation shows)
EXAMPLES = {**GENERIC, **PAPER}
EXAMPLES.pop("KalmanObserver")  # Python-only: checked apart below


# times that visit both sides of the Step, Pulse, TimeSwitch and GradientEstimator switches
TIMES = (0.0, 0.07, 0.37, 1.234)


def _block_classes() -> list[type]:
    found = []
    for pkg in (blocks, blocks.maglev):
        for name in pkg.__all__:
            obj = getattr(pkg, name)
            if isinstance(obj, type) and issubclass(obj, Block) and obj is not Block:
                found.append(obj)
    return found


CLASSES = _block_classes()


def test_discovery_sees_the_library():
    names = {c.__name__ for c in CLASSES}
    assert {"Constant", "LTI", "DiscreteLTI", "Delay", "WZOH", "GaussianNoise", "Function"} <= names


def _defined_kernels(blk: Block) -> list[str]:
    """The kernels a block defines, i.e. not the base class's no-op defaults."""
    out = []
    for name in KERNELS:
        fn = getattr(blk, name)
        if fn is None or fn is getattr(Block, name):
            continue
        out.append(name)
    return out


def _arrays(blk: Block, rng):
    x = rng.uniform(-1.0, 1.0, blk.n_states)
    if blk.state_names == ("k",):  # noise counters are whole numbers
        x = np.array([7.0])
    u = rng.uniform(-1.0, 1.0, blk.input_width)
    return x, u, blk.p.copy()


def _call(fn, name, t, x, u, p, blk):
    """Run one kernel on fresh copies and return what it writes (or returns, for a guard)."""
    x, u, p = x.copy(), u.copy(), p.copy()
    if name == "guard":
        return np.array([fn(t, x, u, p)])
    size = {"output": blk.output_width, "derivative": blk.n_states, "update": blk.n_states}[name]
    out = np.full(size, np.nan)
    fn(t, x, u, p, out)
    return out


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_kernels_compile_and_match_python(cls):
    if cls.python_only:
        pytest.skip(f"{cls.__name__} is python_only")
    if cls.__name__ not in EXAMPLES:
        pytest.fail(
            f"block class {cls.__name__} has no entry in EXAMPLES of tests/blocks/test_kernels_numba.py: "
            "add a small default instance so its kernels are compiled and checked"
        )
    blk = EXAMPLES[cls.__name__]()
    assert type(blk) is cls
    kernels = _defined_kernels(blk)
    assert "output" in kernels or not blk.outputs
    if blk.state_kind == "continuous":
        assert "derivative" in kernels
    if blk.state_kind == "discrete" and blk.n_states:
        assert "update" in kernels
    rng = np.random.default_rng(len(cls.__name__))
    x, u, p = _arrays(blk, rng)
    for name in kernels:
        py = getattr(blk, name)
        jit = numba.njit(py)
        for t in TIMES:
            expected = _call(py, name, t, x, u, p, blk)
            got = _call(jit, name, t, x, u, p, blk)
            # a kernel writes its whole output array
            assert np.all(np.isfinite(expected)), f"{cls.__name__}.{name} left entries unwritten: {expected}"
            # the same IEEE operations in the same order (numba does not enable fastmath); allow a
            # few ulp for libm calls (sin, exp, log, cos) that LLVM may resolve differently
            np.testing.assert_allclose(got, expected, rtol=4 * np.finfo(float).eps, atol=0.0, err_msg=f"{name} t={t}")


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_block_with_parameters_declares_where_its_kernels_read_them(cls):
    # the constructor holds a declared index to its parameters; a block without one reads p by bare offsets
    python_only = {"KalmanObserver": lambda: KalmanObserver(SIMULATION_PARAMS, "ekf", sample_period=1e-3)}
    blk = {**EXAMPLES, **python_only}[cls.__name__]()
    if blk.p.size:
        assert blk.param_index is not None, f"{cls.__name__} declares no param_index"
        assert blk.param_index._fields[0] == blk.param_names[0]


def test_kernels_accept_views_like_the_engine_passes():
    # the engine hands kernels slices of its flat arrays; p of LTI is unpacked by reshaping views
    blk = EXAMPLES["LTI"]()
    big_p = np.concatenate([np.full(3, 9.0), blk.p, np.full(2, 9.0)])
    p = big_p[3 : 3 + blk.p.size]
    x_big = np.array([5.0, 0.3, -0.4, 5.0])
    u_big = np.array([1.0, -0.5, 2.0, 8.0])
    y_big = np.zeros(5)
    jit = numba.njit(blk.output)
    jit(0.0, x_big[1:3], u_big[1:3], p, y_big[1:4])
    # y = C x + D u by hand
    C, D = blk.param("C"), blk.param("D")
    expected = C @ np.array([0.3, -0.4]) + D @ np.array([-0.5, 2.0])
    np.testing.assert_allclose(y_big[1:4], expected, rtol=1e-15, atol=1e-15)
    assert y_big[0] == 0.0 and y_big[4] == 0.0  # neighbours untouched
