"""The record of a run is allocated once, checked against the memory first, and viewed by the Result.

Before, the record was preallocated, filled by the whole run, then copied signal by signal
into the Result: a record with room for one copy ran every step and then died in a
MemoryError, losing the run; and a request far too large failed with numpy's bare error.
"""

from __future__ import annotations

import importlib
import tracemalloc

import numpy as np
import pytest

from blocks import Constant, Function, Integrator, Sine
from systems import Diagram, compiler
from systems.batch import simulate_batch
from systems.simulate import simulate

runtime = importlib.import_module("systems.runtime")

pytestmark = pytest.mark.usefixtures("cache_dir")  # tests/systems/conftest.py: a fresh disk cache

WIDE = 1000  # recorded values per sample: 8 kB a sample


def _wide() -> Diagram:
    """A wide constant and a sine into an integrator: a record of WIDE + 2 values per sample."""
    d = Diagram()
    d.add("c", Constant(np.arange(WIDE, dtype=float)))
    d.add("s", Sine(1.0, 2.0))
    d.add("i", Integrator())
    d.connect("s.y", "i.u")
    return d


def _record_bytes(n_samples: int, runs: int = 1) -> int:
    return 8 * runs * n_samples * (WIDE + 2)


@pytest.fixture(scope="module")
def compiled():
    return compiler.compile_diagram(_wide())


def _one_buffer(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``a`` and ``b`` are views of one array (disjoint parts of it)."""
    return a.base is not None and a.base is b.base


def _peak(run) -> tuple[object, int]:
    """``run()`` and the peak of the memory it allocated (numpy's arrays included)."""
    tracemalloc.start()
    try:
        out = run()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return out, peak


@pytest.mark.parametrize("engine", ["interpreted", "compiled"])
def test_the_record_is_written_once_and_viewed(compiled, engine):
    n = 5000  # 40 MB of record
    res, peak = _peak(lambda: simulate(_wide(), n * 1e-3, 1e-3, engine=engine))
    # before: the record and then a copy of every signal, twice its size
    assert peak < 1.25 * _record_bytes(n + 1), peak
    assert res["c.y"].shape == (n + 1, WIDE) and res["i.y"].shape == (n + 1,)
    assert _one_buffer(res["c.y"], res["i.y"])
    np.testing.assert_array_equal(res["c.y"][-1], np.arange(WIDE))


@pytest.mark.parametrize("stack", [False, True])
def test_a_batch_record_is_written_once(compiled, stack):
    n, runs = 2000, 4
    out, peak = _peak(
        lambda: simulate_batch(_wide(), n * 1e-3, 1e-3, params={"s.amplitude": [1, 2, 3, 4]}, stack=stack)
    )
    # before: each run's record, their copies, and for stack=True the stacked arrays: two or three times this
    assert peak < 1.25 * _record_bytes(n + 1, runs), peak
    if stack:
        assert out["i.y"].shape == (runs, n + 1) and out["c.y"].shape == (runs, n + 1, WIDE)
        assert _one_buffer(out["i.y"], out["c.y"])
        peaks = np.max(np.abs(out["i.y"]), axis=1)  # the integral of a sine scales with its amplitude
        np.testing.assert_allclose(peaks / peaks[0], [1, 2, 3, 4], rtol=1e-12)
    else:
        assert all(_one_buffer(r["i.y"], out[0]["c.y"]) for r in out)


def _counting():
    calls = []

    def fn(t, u, p, y):
        calls.append(t)
        y[0] = u[0]

    d = _wide()
    d.add("f", Function(fn))
    d.connect("i.y", "f.u")
    return d, calls


@pytest.mark.slow  # allocates until the memory check refuses
@pytest.mark.parametrize("engine", ["interpreted", "auto"])
def test_a_record_that_does_not_fit_fails_before_the_run(monkeypatch, engine):
    d, calls = _counting()
    n = 20_000
    need = 8 * (n + 1) * (WIDE + 3)  # c, s, i, f and the time grid
    monkeypatch.setattr(runtime, "available_memory", lambda: need - 1)
    with pytest.raises(MemoryError) as info:
        simulate(d, n * 1e-3, 1e-3, engine=engine)
    msg = str(info.value)
    assert f"{n + 1} samples x {WIDE + 3} recorded values x 8 bytes" in msg and "MiB" in msg
    assert "record=[...]" in msg and "record_every >= 2 would fit" in msg
    assert calls == []  # found out before the first step, not after the last
    monkeypatch.setattr(runtime, "available_memory", lambda: need)  # room for one copy: it runs
    res = simulate(d, n * 1e-3, 1e-3, engine="interpreted", record=["f.y", "c.y"], record_every=2)
    assert len(res) == n // 2 + 1 and len(calls) == n + 1  # f.y is read by no block: stage 0 only


def test_a_batch_record_that_does_not_fit_fails_before_any_run(monkeypatch):
    d, calls = _counting()
    monkeypatch.setattr(runtime, "available_memory", lambda: 10 * 2**20)
    with pytest.raises(MemoryError, match=r"the record of these 3 runs needs .* x 3 runs x 8 bytes.*record_every"):
        simulate_batch(d, 1.0, 1e-3, seeds=[1, 2, 3], engine="interpreted")
    assert calls == []


def test_a_huge_request_names_its_size_and_the_fix():
    avail = runtime.available_memory()
    if avail is not None and avail > 200 * 2**30:
        pytest.skip("this machine has room for 149 GiB")
    d = Diagram()
    d.add("c", Constant(np.zeros(2000)))
    # 10^7 steps x 2000 values: 149 GiB; before, numpy's bare "Unable to allocate 149. GiB"
    with pytest.raises(MemoryError, match=r"needs 149 GiB \(10000001 samples x 2000 recorded values x 8 bytes\)"):
        simulate(d, 1e4, 1e-3, engine="interpreted")
