"""The engine's modules: what both engines share lives in systems.runtime, and no engine module imports in a circle."""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

import numpy as np
import pytest

from blocks import Constant, Function
from systems import Diagram, runtime, simulate

SYSTEMS = Path(__file__).resolve().parents[2] / "systems"
#: The engine's own modules: systems/*.py (the bridge and the maglev subpackages build on them)
ENGINE = {p.stem: p for p in sorted(SYSTEMS.glob("*.py")) if p.stem != "__init__"}


def _engine_imports(path: Path) -> set[str]:
    """The engine modules ``path`` imports, at its top or inside a function (a lazy import still ties the two)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            names = [node.module] if node.module else [a.name for a in node.names]
            found |= {n.split(".")[0] for n in names if n.split(".")[0] in ENGINE}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("systems."):
            found.add(node.module.split(".")[1])
    return found & set(ENGINE)


def test_no_engine_module_imports_in_a_circle():
    # before: simulate.choose_engine imported the compiler, and the compiler imported simulate
    graph = {name: _engine_imports(path) for name, path in ENGINE.items()}
    assert "simulate" not in graph["compiler"] and "compiler" not in graph["runtime"]

    def cycle_from(start: str, path: list[str]) -> list[str] | None:
        for nxt in sorted(graph[path[-1]]):
            if nxt == start:
                return [*path, nxt]
            if nxt not in path:
                found = cycle_from(start, [*path, nxt])
                if found:
                    return found
        return None

    cycles = [c for name in graph if (c := cycle_from(name, [name]))]
    assert not cycles, " -> ".join(cycles[0])


def test_simulation_errors_are_built_in_runtime_only():
    # both engines stop with a status; runtime.drive builds the error (guard_error, divergence_error)
    builders = {
        name
        for name, path in ENGINE.items()
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "SimulationError"
    }
    assert builders == {"runtime"}


def test_spans_cover_every_step_once():
    for n in (1, 7, 199, 200, 201, 1234):
        for progress in (False, True):
            spans = runtime.spans(n, progress)
            assert spans[0][0] == 0 and spans[-1][1] == n + 1  # steps 0 .. n, step n the final sample
            assert all(a[1] == b[0] and a[0] < a[1] for a, b in zip(spans, spans[1:]))
            assert len(spans) == 1 if not progress else min(n + 1, 200) <= len(spans) <= 401  # a bar moves ~200 times


def _overflow_late(t, u, p, y):
    y[0] = u[0] if t < 0.0045 else 1.0 / (u[0] * 1e300 * 1e300)  # 1 / inf = 0: numpy reports the overflow


@pytest.mark.parametrize("progress", [False, True])
def test_a_floating_point_event_is_reported_at_its_step_time(progress):
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("f", Function(_overflow_late))
    d.connect("c.y", "f.u")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(d, 0.01, 1e-3, engine="interpreted", progress=progress)
    assert np.all(res["f.y"][5:] == 0.0) and np.all(res["f.y"][:5] == 1.0)
    (w,) = caught
    assert "6 floating-point event(s)" in str(w.message)  # steps 5 .. 10, stage 0 only: f.y is read by no block
    assert "the first overflow in _overflow_late" in str(w.message) and "at t = 0.005 s" in str(w.message)
    assert w.filename == __file__  # the warning points at the call of simulate
