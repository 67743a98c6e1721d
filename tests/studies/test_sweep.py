"""The sweep runner (``studies.sweep``): what travels to workers, resuming, claims, killed workers and
clients, determinism over executors, and the progress bar.

The computations the workers run live in ``sweep_cases.py`` beside this file (a worker imports them by
name); each leaves a marker file per computation, so that the tests count what was computed and where.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import pickle
import signal
import subprocess
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from blocks import Function
from studies import run_study, sweep
from studies.common import loop_case, run_key, simulate_loop, unpack_run
from studies.sweep import Builder, Case, Runner, SweepError, reference, run_cases

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))  # spawned workers get this path too
import sweep_cases  # noqa: E402


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its parent) is not running
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def _finished(out: Path) -> dict[str, str]:
    """The finished runs in ``out`` (not a temporary file a killed writer left): file -> its case ``x``."""
    done = {}
    for p in out.glob("*.npz"):
        if ".tmp" not in p.name:
            with np.load(p) as z:
                done[p.name] = f"{np.sqrt(float(z['y'])):g}" if "y" in z.files else None
    return done


def _gone(pids, timeout: float = 15.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.2)
    return False


# -- what travels ------------------------------------------------------------------------------------
def module_kernel(t, u, p, y):
    y[0] = 2.0 * u[0] + 1.0


def test_a_function_block_of_a_lambda_or_closure_refuses_pickling_and_names_itself():
    with pytest.raises(pickle.PicklingError, match=r"Function\[.*<lambda>\].*cannot be pickled.*Send a builder"):
        pickle.dumps(Function(lambda t, u, p, y: None))

    def local(t, u, p, y):
        y[0] = u[0]

    with pytest.raises(pickle.PicklingError, match=r"Function\[.*<locals>.local\].*builder"):
        pickle.dumps(Function(local))
    # copies (with_params, deepcopy) of such a block still work: only pickling refuses
    blk = Function(local)
    assert blk.with_params().evaluate(0.0, u=[4.0])[0].tolist() == [4.0]


def test_a_function_block_of_a_module_level_function_pickles_by_reference():
    blk = Function(module_kernel)
    back = pickle.loads(pickle.dumps(blk))
    assert back.fn is module_kernel and back.output is not blk.output  # its kernel wrapper made anew
    assert back.evaluate(0.0, u=[1.5])[0].tolist() == blk.evaluate(0.0, u=[1.5])[0].tolist() == [4.0]


def test_only_module_level_functions_travel():
    assert reference(run_key) == "studies.common:run_key"
    with pytest.raises(TypeError, match="lambda or a local function"):
        Case({"x": 1}, lambda: {})
    with pytest.raises(TypeError, match="Builder: the builder .*lambda"):
        Builder.of(lambda: None)
    with pytest.raises(AttributeError, match="has no 'nowhere'"):
        Builder("studies.common:nowhere")()
    from blocks import Constant
    from systems.maglev.sensorless_loop import sensorless_loop

    # a block (or a diagram) is not plain data: the builder builds it where the case runs
    with pytest.raises(TypeError, match=r"kwargs\['reference'\] is a Constant, not plain data"):
        Builder.of(sensorless_loop, reference=Constant(0.0))
    with pytest.raises(TypeError, match=r"Case x: args\['fn'\] is a function"):
        Case({"x": 1}, sweep_cases.square, {"x": 1.0, "fn": sweep_cases.square}, label="x")


@pytest.mark.slow
def test_the_paper_and_sensorless_loops_built_from_pickled_builders_in_a_fresh_process_are_bitwise_equal():
    from systems.maglev.loops import paper_loop
    from systems.maglev.observer import SIMULATION_TUNING
    from systems.maglev.sensorless_loop import sensorless_loop

    runs = [
        (Builder.of(paper_loop, mode="sensorless", noise=0.003, seed=3), 0.05, SIMULATION_TUNING.eps / 300),
        (Builder.of(sensorless_loop, mode="sensorless", noise=0.003, noise_period=1e-4, seed=2), 0.2, 1e-4),
    ]
    record = ["q", "q_hat", "lam_hat", "R_hat"]
    cases = [(simulate_loop, {"build": b, "t_final": t, "dt": dt, "record": record, "record_every": 1,
                              "engine": "compiled"}) for b, t, dt in runs]  # fmt: skip
    local = sweep.run_chunk(cases)
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        remote = pool.submit(sweep_cases.unpickle_and_run, pickle.dumps(cases)).result()
    for (ok_l, here), (ok_r, there) in zip(local, remote):
        assert ok_l == ok_r == "ok", (here, there)
        here, there = unpack_run(here), unpack_run(there)
        assert str(here["_engine"]) == str(there["_engine"]) == "compiled"
        for name in ["t", *record]:
            assert np.array_equal(here[name], there[name]), name  # bitwise: the same compiled loop, the same seeds


# -- resuming and failing ------------------------------------------------------------------------------
def test_a_rerun_computes_only_the_missing_cases_and_fresh_all(tmp_path):
    out, log = tmp_path / "runs", tmp_path / "log"
    with Runner(jobs=0) as runner:
        run_cases(sweep_cases.cases(3, 0.0, str(log)), out, runner, progress=False)
        got = run_cases(sweep_cases.cases(5, 0.0, str(log)), out, runner, progress=False)
        assert [float(d["y"]) for d in got] == [0.0, 1.0, 4.0, 9.0, 16.0]
        assert {x: len(p) for x, p in sweep_cases.computed(log).items()} == {str(x): 1 for x in range(5)}
        written: set = set()
        run_cases(sweep_cases.cases(5, 0.0, str(log)), out, runner, progress=False, fresh=True, written=written)
        assert all(len(p) == 2 for p in sweep_cases.computed(log).values()) and len(written) == 5
        # fresh computes a case once per run, not once per call
        run_cases(sweep_cases.cases(5, 0.0, str(log)), out, runner, progress=False, fresh=True, written=written)
        assert all(len(p) == 2 for p in sweep_cases.computed(log).values())
    assert not list(out.glob("*.claim")) and not list(out.glob("*.tmp*"))


def test_a_damaged_case_is_recomputed_with_a_warning_naming_it(tmp_path):
    out, log = tmp_path / "runs", tmp_path / "log"
    with Runner(jobs=0) as runner:
        run_cases(sweep_cases.cases(2, 0.0, str(log)), out, runner, progress=False)
        path = out / f"{run_key({'x': 1.0})}.npz"
        path.write_bytes(path.read_bytes()[:40])
        with pytest.warns(RuntimeWarning, match=rf"cached run {path} cannot be read.*recomput"):
            got = run_cases(sweep_cases.cases(2, 0.0, str(log)), out, runner, progress=False)
    assert float(got[1]["y"]) == 1.0
    assert {x: len(p) for x, p in sweep_cases.computed(log).items()} == {"0": 1, "1": 2}


def test_a_failing_case_is_named_and_every_finished_case_is_kept(tmp_path):
    out = tmp_path / "runs"
    cases = [Case({"x": x}, sweep_cases.square, {"x": x}) for x in (1.0, 2.0)]
    cases.insert(1, Case({"x": "bad"}, sweep_cases.fail, {"x": 7.0}, label="the bad one"))
    with Runner(jobs=0) as runner, pytest.raises(SweepError, match=r"case the bad one failed: ValueError: no value"):
        run_cases(cases, out, runner, progress=False)
    assert (out / f"{run_key({'x': 1.0})}.npz").exists()
    assert not list(out.glob("*.claim"))


@pytest.mark.slow
def test_a_killed_worker_loses_no_finished_case(tmp_path):
    out, log, flag = tmp_path / "runs", tmp_path / "log", tmp_path / "died"
    cases = sweep_cases.cases(6, 0.2, str(log))
    cases[4] = Case({"x": 4.0}, sweep_cases.die_once, {"x": 4.0, "flag": str(flag), "log": str(log)})
    with Runner(jobs=2) as runner, pytest.warns(RuntimeWarning, match="a worker process died"):
        got = run_cases(cases, out, runner, progress=False, chunk=1)
    assert flag.exists() and [float(d["y"]) for d in got] == [float(x * x) for x in range(6)]
    # computed again: at most the chunks in flight when the pool broke (two per worker), never a returned one
    done = sweep_cases.computed(log)
    assert all(len(done[str(x)]) >= 1 for x in range(6)) and sum(len(p) for p in done.values()) <= 6 + 4


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [0, 2])
def test_a_killed_client_resumes_losing_no_finished_case(tmp_path, jobs):
    out, log = tmp_path / "runs", tmp_path / "log"
    n = 12
    cmd = [sys.executable, str(HERE / "sweep_cases.py"), str(out), str(log), str(n), str(jobs), "0.3"]
    client = subprocess.Popen(cmd)
    try:
        deadline = time.monotonic() + 120
        while len(_finished(out)) < 3 and time.monotonic() < deadline and client.poll() is None:
            time.sleep(0.05)
        assert client.poll() is None, "the client ended before it could be killed"
        client.send_signal(signal.SIGKILL)  # nothing of it runs after this: no handler, no finally
        client.wait(timeout=30)
    finally:
        if client.poll() is None:
            client.kill()
    finished = _finished(out)
    before = sweep_cases.computed(log)
    assert 3 <= len(finished) < n
    assert list(out.glob("*.claim")), "the killed client left no claim: nothing to take over"
    workers = {pid for pids in before.values() for pid in pids}
    assert _gone(workers), "workers of the killed client still run"
    # resume: the killed client's claims are stale (its pid is gone) and taken over; finished cases are read
    with Runner(jobs=0) as runner:
        got = run_cases(sweep_cases.cases(n, 0.0, str(log)), out, runner, progress=False)
    assert [float(d["y"]) for d in got] == [float(x * x) for x in range(n)]
    after = sweep_cases.computed(log)
    # what was finished before the kill was read, not computed again (the files name the runs by the
    # library's sources too: a tree edited meanwhile would be a new key, and computed anew by design)
    for x in finished.values():
        assert after[x] == before[x], x
    assert not list(out.glob("*.claim"))


def _children(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (Linux)."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").exists(), reason="reads the process table in /proc")
def test_a_terminated_study_gives_up_its_claims_and_stops_its_workers(tmp_path):
    out = tmp_path / "study"
    short = ["t_final=0.3", "seeds=2", "resistances=[2.52]", "engine=interpreted", "linear_analysis=false"]
    cmd = [sys.executable, "-m", "studies", "run", "sensorless", "--out", str(out), "--jobs", "2", "--no-progress"]
    client = subprocess.Popen(cmd + [a for kv in short for a in ("--set", kv)], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not _finished(out / "runs") and time.monotonic() < deadline and client.poll() is None:
            time.sleep(0.1)
        workers = _children(client.pid)
        client.send_signal(signal.SIGTERM)
        err = client.communicate(timeout=60)[1]
    finally:
        if client.poll() is None:
            client.kill()
    assert client.returncode == 128 + signal.SIGTERM, err
    assert _finished(out / "runs") and not list((out / "runs").glob("*.claim"))
    assert len(workers) >= 2 and _gone(workers), "the terminated study's workers still run"


@pytest.mark.slow
def test_two_runs_of_one_sweep_into_one_folder_compute_no_case_twice(tmp_path):
    out, log = tmp_path / "runs", tmp_path / "log"
    n = 24
    cmd = [sys.executable, str(HERE / "sweep_cases.py"), str(out), str(log), str(n), "0", "0.25"]
    clients = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [c.communicate(timeout=300)[0] for c in clients]
    assert [c.returncode for c in clients] == [0, 0] and all("done" in o for o in outputs)
    done = sweep_cases.computed(log)
    assert sorted(done, key=float) == [str(x) for x in range(n)]
    assert all(len(p) == 1 for p in done.values()), done  # each case computed once, by one of them
    assert len({p[0] for p in done.values()}) == 2  # and both did some of the work
    assert not list(out.glob("*.claim"))


def test_the_claim_of_a_dead_process_is_taken_over_and_a_live_one_is_not(tmp_path):
    out, log = tmp_path / "runs", tmp_path / "log"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    claims = sweep.Claims(out)
    path = out / f"{run_key({'x': 0.0})}.claim"
    path.write_text(json.dumps({"pid": dead.pid, "host": claims.me["host"], "start": "0", "token": "x"}))
    assert claims.stale(path)
    with Runner(jobs=0) as runner:
        got = run_cases(sweep_cases.cases(1, 0.0, str(log)), out, runner, progress=False)
    assert float(got[0]["y"]) == 0.0 and not path.exists()
    live = {"pid": os.getppid(), "host": claims.me["host"], "start": sweep._process_start(os.getppid()), "token": "y"}
    path.write_text(json.dumps(live))
    assert not claims.stale(path) and not claims.take(path)
    far = {"pid": 1, "host": "another-host", "start": None, "token": "z"}
    path.write_text(json.dumps(far))
    assert not claims.stale(path)  # fresh: its owner may be alive there
    old = time.time() - sweep.CLAIM_TIMEOUT - 10
    os.utime(path, (old, old))
    assert claims.stale(path) and claims.take(path)
    claims.release(path)
    assert not path.exists()


# -- determinism over executors -------------------------------------------------------------------------
@pytest.fixture
def dask_cluster(monkeypatch):
    """A LocalCluster of two single-threaded worker processes, closed (workers and all) after the test."""
    distributed = pytest.importorskip("distributed")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), *sys.path]))
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        yield cluster
    finally:
        pids = [w.pid for w in cluster.workers.values() if w.pid]
        cluster.close()
        assert _gone(pids), "dask workers still run after the cluster closed"


@pytest.mark.slow
def test_a_sweep_gives_the_same_arrays_in_process_in_local_processes_and_on_a_dask_cluster(tmp_path, dask_cluster):
    cases = sweep_cases.cases(9, 0.2, None)  # long enough that both workers take some
    results = {}
    for name, runner, chunk in (
        ("in-process", Runner(jobs=0), None),
        ("processes", Runner(jobs=2), 2),
        ("dask", Runner(dask=dask_cluster.scheduler_address), 4),
    ):
        with runner:
            results[name] = run_cases(cases, tmp_path / name, runner, progress=False, chunk=chunk)
            assert runner.workers == (1 if name == "in-process" else 2)
    ys = {name: [float(d["y"]) for d in got] for name, got in results.items()}
    assert ys["in-process"] == ys["processes"] == ys["dask"] == [float(x * x) for x in range(9)]
    pids = {name: {int(d["pid"]) for d in got} for name, got in results.items()}
    assert pids["in-process"] == {os.getpid()} and len(pids["processes"]) == 2 and os.getpid() not in pids["dask"]


SHORT_SENSORLESS = {
    "t_final": 0.1,
    "seeds": 2,
    "resistances": [2.52],
    "engine": "interpreted",
    "record_every": 10,
    "paper_steps_per_period": 40,
    "linear_analysis": False,
}


@pytest.mark.slow
def test_the_sensorless_study_has_bitwise_equal_summaries_in_process_on_2_processes_and_on_dask(tmp_path):
    heads = {}
    for name, options in (
        ("in-process", {"jobs": 0}),
        ("processes", {"jobs": 2, "chunk": 3}),
        ("dask", {"dask": "local", "jobs": 2}),
    ):
        out = run_study("sensorless", tmp_path / name, dict(SHORT_SENSORLESS), progress=False, **options)
        heads[name] = json.loads((out / "summary.json").read_text())["headline"]
    assert heads["in-process"] == heads["processes"] == heads["dask"]  # floats to the last bit, through JSON
    # and the intervals over the seeds are there
    scheme = next(r for r in heads["dask"]["main"] if r["case"].startswith("scheme"))
    ci = scheme["ci"]["track RMS [mm]"]
    assert ci["n"] == 2 and ci["low"] <= scheme["track RMS [mm]"] <= ci["high"]


# -- progress and options -------------------------------------------------------------------------------
def test_the_progress_bar_counts_cases_cached_and_finished(tmp_path, capsys):
    out, log = tmp_path / "runs", tmp_path / "log"
    with Runner(jobs=0) as runner:
        run_cases(sweep_cases.cases(2, 0.0, str(log)), out, runner, name="demo")
        capsys.readouterr()
        run_cases(sweep_cases.cases(3, 0.0, str(log)), out, runner, name="demo")
    err = capsys.readouterr().err
    assert "demo (in-process)" in err and "3/3" in err and "cached=2" in err


def test_bad_runner_options_are_refused_with_what_is_valid():
    with pytest.raises(ValueError, match="--jobs must be a whole number >= 0"):
        Runner(jobs=-1)
    with pytest.raises(ValueError, match="--jobs sets the workers of --dask local"):
        Runner(jobs=2, dask="tcp://somewhere:8786")
    with pytest.raises(ValueError, match="--chunk must be >= 1"):
        sweep.chunk_size(10, 2, chunk=0)
    from studies.__main__ import main

    with pytest.raises(SystemExit) as err:
        main(["run", "operators", "--jobs", "-2"])
    assert err.value.code == 2


def test_a_loop_case_keys_its_run_by_its_settings_not_by_where_it_runs():
    from systems.maglev.sensorless_loop import sensorless_loop

    a = loop_case({"seed": 1}, Builder.of(sensorless_loop, seed=1), 1.0, 1e-4, ["q"], 10, "auto")
    b = loop_case({"seed": 1}, Builder.of(sensorless_loop, seed=1), 1.0, 1e-4, ["q"], 10, "auto")
    c = loop_case({"seed": 2}, Builder.of(sensorless_loop, seed=2), 1.0, 1e-4, ["q"], 10, "auto")
    assert run_key(a.key) == run_key(b.key) != run_key(c.key)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pickle.loads(pickle.dumps(a))  # a case travels: plain data and functions by name
