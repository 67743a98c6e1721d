"""Batch runs equal the loop of their single runs; seeds, stacking and failed runs."""

from __future__ import annotations

import numpy as np
import pytest

from blocks import Delay, Gain, GaussianNoise, Integrator, LowPass, Sum, UniformNoise
from systems import Diagram, SimulationError, compiler
from systems.batch import run_seed, seed_params, simulate_batch
from systems.simulate import simulate

pytestmark = pytest.mark.usefixtures("cache_dir")  # tests/systems/conftest.py: a fresh disk cache


def noisy_loop() -> Diagram:
    """Two noise sources at two rates into a filter, a delay and a loop that diverges when ``k.k`` > 0."""
    d = Diagram()
    d.add("gn", GaussianNoise(0.5, sample_period=0.004, seed=1))
    d.add("un", UniformNoise(-1.0, 1.0, seed=2))
    d.add("sum", Sum("++"))
    d.add("lp", LowPass(30.0))
    d.add("dl", Delay(0.01))
    d.add("k", Gain(-2.0))
    d.add("ig", Integrator(1.0))
    d.connect("gn.y", "sum.u1")
    d.connect("un.y", "sum.u2")
    d.connect("sum.y", "lp.u")
    d.connect("lp.y", "dl.u")
    d.connect("ig.y", "k.u")
    d.connect("k.y", "ig.u")
    return d


T, DT = 0.2, 1e-3


@pytest.fixture(scope="module")
def diagram():
    d = noisy_loop()
    compiler.compile_diagram(d)  # once for the module
    return d


def _equal(a, b):
    assert a.signals == b.signals
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_seeds_equal_single_runs(diagram):
    seeds = [0, 7, 123456789]
    batch = simulate_batch(diagram, T, DT, seeds=seeds)
    assert [r.info["run"] for r in batch] == [0, 1, 2] and [r.info["seed"] for r in batch] == seeds
    for seed, res in zip(seeds, batch):
        overrides = seed_params(diagram, seed)
        assert set(overrides) == {"gn.seed", "un.seed"}
        _equal(res, simulate(diagram, T, DT, params=overrides, engine="interpreted"))
        _equal(res, simulate(diagram, T, DT, params=overrides, engine="compiled"))
    # different run seeds give different noise; the two blocks of one run draw different streams
    assert not np.array_equal(batch[0]["gn.y"], batch[1]["gn.y"])
    assert overrides["gn.seed"] != overrides["un.seed"]


def test_params_list_and_mapping_agree(diagram):
    gains = [-1.0, -2.0, -4.0]
    a = simulate_batch(diagram, T, DT, params=[{"k.k": g, "lp.a": 10.0 * -g} for g in gains], threads=1)
    b = simulate_batch(diagram, T, DT, params={"k.k": gains, "lp.a": [10.0, 20.0, 40.0]})
    for ra, rb, g in zip(a, b, gains):
        _equal(ra, rb)
        single = simulate(diagram, T, DT, params={"k.k": g, "lp.a": -10.0 * g}, engine="interpreted")
        _equal(ra, single)
    # ig' = g ig: RK4 at g dt <= 4e-3 is exact to ~1e-12 relative
    np.testing.assert_allclose(a[2]["ig.y"], np.exp(-4.0 * a[2].t), rtol=1e-10)


def test_params_with_seeds_and_interpreted_batch(diagram):
    params = [{"lp.a": 5.0}, {"lp.a": 50.0}]
    compiled = simulate_batch(diagram, T, DT, params=params, seeds=[3, 4])
    interpreted = simulate_batch(diagram, T, DT, params=params, seeds=[3, 4], engine="interpreted")
    for rc, ri in zip(compiled, interpreted):
        _equal(rc, ri)
    assert compiled[0].info["engine"] == "compiled" and interpreted[0].info["engine"] == "interpreted"


def test_stack(diagram):
    runs = simulate_batch(diagram, T, DT, seeds=range(4), record=["lp.y", "dl.y"])
    st = simulate_batch(diagram, T, DT, seeds=range(4), record=["lp.y", "dl.y"], stack=True)
    assert st["lp.y"].shape == (4, len(runs[0])) and st.info["runs"] == 4 and st.info["errors"] == {}
    for r, res in enumerate(runs):
        np.testing.assert_array_equal(st["lp.y"][r], res["lp.y"])


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_failed_run_raises_or_is_kept(diagram):
    params = {"k.k": [-1.0, 4000.0, -3.0]}  # run 1: ig ~ e^{4000 t} overflows near t = 0.18 s
    with pytest.raises(SimulationError) as info:
        simulate_batch(diagram, T, DT, params=params)
    err = info.value
    assert err.run == 1 and "diverged" in str(err) and len(err.results) == 3
    kept = simulate_batch(diagram, T, DT, params=params, on_error="keep")
    with pytest.raises(SimulationError) as single:
        simulate(diagram, T, DT, params={"k.k": 4000.0}, engine="interpreted")
    assert kept[1].info["error"] == str(single.value) and kept[1].info["error_block"] == single.value.block
    _equal(kept[1], single.value.result)
    assert "error" not in kept[0].info and len(kept[0]) == len(kept[2]) == 201
    st = simulate_batch(diagram, T, DT, params=params, on_error="keep", stack=True, record=["ig.y"])
    assert set(st.info["errors"]) == {1}
    n = len(single.value.result)
    assert np.all(np.isnan(st["ig.y"][1, n:])) and np.all(np.isfinite(st["ig.y"][1, :n]))


def test_run_seed():
    assert run_seed(5, 1) == run_seed(5, 1)
    values = {run_seed(s, b) for s in range(50) for b in range(4)}
    assert len(values) == 200 and all(0 <= v < 2**53 for v in values)
    with pytest.raises(ValueError, match="seed"):
        run_seed(-1, 0)


def test_bad_requests(diagram):
    with pytest.raises(ValueError, match="params=.*seeds=.*x0="):
        simulate_batch(diagram, T, DT)
    with pytest.raises(ValueError, match="2 parameter sets, 3 seeds: give one of each per run"):
        simulate_batch(diagram, T, DT, params=[{}, {}], seeds=[1, 2, 3])
    with pytest.raises(ValueError, match="one entry per run"):
        simulate_batch(diagram, T, DT, params={"k.k": [1.0, 2.0], "lp.a": [1.0]})
    with pytest.raises(ValueError, match="on_error"):
        simulate_batch(diagram, T, DT, seeds=[1], on_error="ignore")


def test_batch_and_compiled_runs_check_their_arguments_as_simulate_does(diagram):
    with pytest.raises(TypeError, match=r"t_final must be a number of seconds .*got '0\.2' \(str\)"):
        simulate_batch(diagram, "0.2", DT, seeds=[1])
    # before: 200.5 steps ran as 200, without a word
    with pytest.raises(ValueError, match=r"t_final = 0\.2005 s is 200\.5 steps of dt = 0\.001 s.*use 0\.2 or 0\.201 s"):
        simulate_batch(diagram, 0.2005, DT, seeds=[1])
    with pytest.raises(ValueError, match=r"t_final = 0\.2005 s is 200\.5 steps"):
        compiler.compile_diagram(diagram).simulate(0.2005, DT)
    with pytest.raises(ValueError, match=r"unknown engine 'fast'"):
        simulate_batch(diagram, T, DT, seeds=[1], engine="fast")


def test_batch_records_by_the_names_given(diagram):
    runs = simulate_batch(diagram, T, DT, seeds=[1, 2], record=["dl.u", "ig.y"], stack=True)
    assert runs.signals == ["dl.u", "ig.y"] and runs["lp.y"] is runs["dl.u"]  # before: "lp.y", "ig.y"
    assert runs["dl.u"].shape == (2, round(T / DT) + 1)


def test_run_seed_names_a_seed_of_the_wrong_kind():
    for bad in ("x", None, 1.5, -1, 2**64, True):
        with pytest.raises(
            (TypeError, ValueError), match=r"run_seed: parameter seed must be an integer in \[0, 2\*\*64\)"
        ):
            run_seed(bad, 0)
    with pytest.raises(ValueError, match=r"parameter block_seed must be"):
        run_seed(1, -2)
