"""Kernels read parameters by name (``blocks.param_index``), and ``Block.evaluate`` runs them in one call.

The index is checked against the parameters a constructor declares, no kernel of the library reads a
bare offset, and numba compiles a named offset to the machine code of the literal one.
"""

from __future__ import annotations

import ast
import re
from collections import namedtuple
from pathlib import Path

import numba
import numpy as np
import pytest

from blocks import Block, DiscreteLTI, Gain, LowPass, UniformNoise, param_index
from blocks.continuous import _LOWPASS

ROOT = Path(__file__).resolve().parents[2]

# -- the index ----------------------------------------------------------------------------------


def test_offsets_follow_the_declared_sizes():
    idx = param_index("Filter", "k", ("Q", 4), "R", ("table", None))
    assert idx == (0, 1, 5, 6) and idx._fields == ("k", "Q", "R", "table")
    assert (idx.k, idx.Q, idx.R, idx.table) == (0, 1, 5, 6)
    assert type(idx).__name__ == "FilterParams"


@pytest.mark.parametrize(
    "fields, match",
    [
        (
            ("a", ("t", None), "b"),
            r"parameter 'b' follows 't', whose size varies, so it has no fixed offset; end the index at 't'",
        ),
        (("a", "a"), r"parameter 'a' is named twice"),
        (("_a",), r"'_a' is not a parameter name"),
        (("lambda",), r"'lambda' is not a parameter name"),
        ((("Q", 0),), r"the size of 'Q' must be an integer >= 1 or None \(any\), got 0"),
        ((("Q", 2.0),), r"the size of 'Q' must be an integer >= 1 or None \(any\), got 2\.0"),
    ],
)
def test_a_malformed_index_is_refused_by_name(fields, match):
    with pytest.raises(ValueError, match=r"param_index\('X'\): " + match):
        param_index("X", *fields)


def _block(params, index) -> Block:
    return Block(outputs={"y": 1}, params=params, param_index=index)


def test_the_constructor_holds_the_index_to_the_declared_parameters():
    ok = _block({"n": 2.0, "A": [1.0, 2.0, 3.0], "B": 4.0}, param_index("X", "n", ("A", None)))
    assert ok.param_index.A == 1  # ends at a parameter of any size: B is read through a layout helper
    with pytest.raises(TypeError, match=r"Block: param_index names the parameters \['b', 'a'\], the constructor"):
        _block({"a": 1.0, "b": 2.0}, param_index("X", "b", "a"))
    with pytest.raises(TypeError, match=r"names the parameters \['a'\], the constructor declares \['a', 'b'\]"):
        _block({"a": 1.0, "b": 2.0}, param_index("X", "a"))  # a forgotten parameter
    with pytest.raises(TypeError, match=r"puts parameter a at offset 0 with 2 entries, the constructor at 0 with 1"):
        _block({"a": 1.0, "b": 2.0}, param_index("X", ("a", 2), "b"))
    with pytest.raises(TypeError, match=r"Block: param_index must be made by blocks.param_index"):
        _block({"a": 1.0}, namedtuple("Own", "a")(0))


def test_a_class_declares_its_index_once_for_every_instance():
    class Scaled(Block):
        param_index = param_index("Scaled", "k", "offset")

        def __init__(self, k, offset, swap=False):
            params = {"offset": offset, "k": k} if swap else {"k": k, "offset": offset}
            super().__init__(inputs={"u": 1}, outputs={"y": 1}, params=params)

    assert Scaled(2.0, 1.0).param_index.offset == 1
    with pytest.raises(TypeError, match=r"Scaled: param_index names the parameters \['k', 'offset'\]"):
        Scaled(2.0, 1.0, swap=True)  # the constructor drifted from the declaration


# -- no bare offsets ------------------------------------------------------------------------------


def _int(node) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) is int


def _bare_offsets(path: Path) -> list[str]:
    """``p[3]``, ``p[4:20]``: a literal offset into a parameter vector named ``p``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == "p":
            s = node.slice
            bounds = (s.lower, s.upper) if isinstance(s, ast.Slice) else (s,)
            if any(_int(b) for b in bounds):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_no_kernel_reads_a_parameter_at_a_bare_offset():
    files = sorted((ROOT / "blocks").rglob("*.py")) + sorted((ROOT / "systems" / "maglev").rglob("*.py"))
    found = [hit for path in files for hit in _bare_offsets(path)]
    assert not found, "read p through the block's param_index:\n" + "\n".join(found)


# -- what numba makes of it ---------------------------------------------------------------------


def _literal(t, x, u, p, dx):
    dx[0] = p[0] * (u[0] - x[0])


def _asm(fn) -> list[str]:
    """The optimized machine code of ``fn`` as the engine compiles kernels (views in, no NRT), symbols blanked."""
    view = numba.float64[:]
    jit = numba.njit(
        numba.void(numba.float64, view, view, view, view), no_cpython_wrapper=True, _nrt=False, error_model="numpy"
    )(fn)
    text = jit.inspect_asm(jit.signatures[0])
    lines = [re.sub(r"_ZN\S+", "SYMBOL", line) for line in text.splitlines()]
    return [line for line in lines if line.strip() and not line.lstrip().startswith((".", "#"))]


def test_a_named_offset_is_the_machine_code_of_a_literal_one():
    assert _LOWPASS.a == 0
    named = _asm(LowPass.derivative)
    assert named == _asm(_literal) and any("mul" in line for line in named)


# -- Block.evaluate -----------------------------------------------------------------------------


def test_evaluate_continuous_discrete_and_stateless_blocks():
    y, dx = LowPass(2.0, x0=1.0).evaluate(0.0, u=[3.0])
    assert y.tolist() == [1.0] and dx.tolist() == [2.0 * (3.0 - 1.0)]
    A, B, C, D = [[0.5, 0.1], [0.0, 0.2]], [[1.0], [2.0]], [[1.0, -1.0]], [[0.25]]
    y, xn = DiscreteLTI((A, B, C, D), 0.1).evaluate(0.0, x=[1.0, 2.0], u=[4.0])
    np.testing.assert_array_equal(y, np.array(C) @ [1.0, 2.0] + np.array(D) @ [4.0])
    np.testing.assert_array_equal(xn, np.array(A) @ [1.0, 2.0] + np.array(B) @ [4.0])
    y, dx = Gain(-3.0, size=2).evaluate(0.0, u=[1.0, 2.0])
    assert y.tolist() == [-3.0, -6.0] and dx.shape == (0,)
    y, xn = UniformNoise(5.0, 5.0).evaluate(0.0)  # a counter state: the update counts the draw
    assert y.tolist() == [5.0] and xn.tolist() == [1.0]


def test_evaluate_defaults_are_the_blocks_own_and_results_are_new_arrays():
    f = LowPass(2.0, x0=1.0)
    y, dx = f.evaluate(0.0)  # x0, u = 0, its own p
    assert y.tolist() == [1.0] and dx.tolist() == [-2.0]
    y[0] = 99.0
    assert f.x0.tolist() == [1.0] and f.evaluate(0.0)[0].tolist() == [1.0]
    x = np.array([0.5])
    assert f.evaluate(0.0, x=x, u=[1.0], p=[10.0])[1].tolist() == [5.0] and x.tolist() == [0.5]


def test_evaluate_names_the_block_and_the_size_it_wanted():
    f = LowPass(2.0)
    with pytest.raises(ValueError, match=r"LowPass.evaluate: x has 2 entries; the block has 1 state\(s\)"):
        f.evaluate(0.0, x=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"LowPass.evaluate: u has 0 entries; its kernel u has 1"):
        f.evaluate(0.0, u=[])
    with pytest.raises(ValueError, match=r"LowPass.evaluate: p has 2 entries; the block has 1 parameter entries"):
        f.evaluate(0.0, p=[1.0, 2.0])
    with pytest.raises(TypeError, match=r"LowPass.evaluate: u must be real numbers, got 'abc'"):
        f.evaluate(0.0, u="abc")


def test_evaluate_shows_an_entry_a_kernel_forgot_as_nan():
    class Half(Block):
        def __init__(self):
            super().__init__(outputs={"y": 2})

        @staticmethod
        def output(t, x, u, p, y):
            y[0] = 1.5

    y, _ = Half().evaluate(0.0)
    assert y[0] == 1.5 and np.isnan(y[1])
