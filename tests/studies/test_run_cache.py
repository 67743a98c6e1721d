"""The store of finished study runs (``StudyContext.cached``): what its key covers, concurrent writers, damaged files."""

from __future__ import annotations

import multiprocessing
import warnings

import numpy as np
import pytest

from studies import common
from studies.common import StudyContext

# large enough that writing it takes a while, so that two writers overlap
BIG = 1_500_000


def _big_run() -> dict:
    return {"y": np.random.default_rng(7).standard_normal(BIG), "n": np.array(BIG)}


def _counting(calls: list):
    def compute() -> dict:
        calls.append(1)
        return {"y": np.arange(4.0)}

    return compute


def test_an_upgraded_package_is_a_new_key(tmp_path, monkeypatch):
    calls: list = []
    StudyContext("x", tmp_path, {}).cached({"seed": 1}, _counting(calls))
    StudyContext("x", tmp_path, {}).cached({"seed": 1}, _counting(calls))
    assert calls == [1]  # the same versions: served from runs/
    for pkg in ("scipy", "control", "numba", "filterpy", "numpy"):
        upgraded = dict(common.versions(), **{pkg: "999.0"})
        monkeypatch.setattr(common, "versions", lambda upgraded=upgraded: upgraded)
        before = len(calls)
        StudyContext("x", tmp_path, {}).cached({"seed": 1}, _counting(calls))
        assert len(calls) == before + 1, f"a run computed with another {pkg} was served"


def _race(out: str, barrier, queue) -> None:
    try:

        def compute() -> dict:
            data = _big_run()
            barrier.wait(timeout=60)  # both computed: now both write at once
            return data

        got = StudyContext("x", out, {}).cached({"race": 1}, compute)
        queue.put(("ok", float(np.sum(got["y"]))))
    except BaseException as err:  # noqa: BLE001 - reported to the parent, which fails the test
        queue.put(("error", f"{type(err).__name__}: {err}"))


@pytest.mark.slow
def test_two_processes_writing_one_run_both_finish(tmp_path):
    ctx = multiprocessing.get_context("fork")
    expected = float(np.sum(_big_run()["y"]))
    for trial in range(3):
        out = tmp_path / f"trial{trial}"
        barrier, queue = ctx.Barrier(2), ctx.Queue()
        procs = [ctx.Process(target=_race, args=(str(out), barrier, queue)) for _ in range(2)]
        for p in procs:
            p.start()
        reports = [queue.get(timeout=120) for _ in procs]
        for p in procs:
            p.join(timeout=60)
        assert [r[0] for r in reports] == ["ok", "ok"], reports
        assert all(r[1] == expected for r in reports)
        files = sorted(f.name for f in (out / "runs").iterdir())
        assert len(files) == 1 and files[0].endswith(".npz") and ".tmp" not in files[0], files
        # the file left is whole: a new process is served it without computing
        again = StudyContext("x", out, {}).cached({"race": 1}, lambda: pytest.fail("recomputed a finished run"))
        assert float(np.sum(again["y"])) == expected


@pytest.mark.parametrize("damage", ["empty", "truncated", "text"])
def test_a_damaged_run_is_named_and_recomputed(tmp_path, damage):
    calls: list = []
    StudyContext("x", tmp_path, {}).cached({"seed": 1}, _counting(calls))
    (path,) = (tmp_path / "runs").glob("*.npz")
    raw = path.read_bytes()
    path.write_bytes({"empty": b"", "truncated": raw[: len(raw) // 2], "text": b"not a run\n"}[damage])
    with pytest.warns(RuntimeWarning, match=rf"cached run {path}.*cannot be read.*recomput"):
        got = StudyContext("x", tmp_path, {}).cached({"seed": 1}, _counting(calls))
    assert calls == [1, 1]
    np.testing.assert_array_equal(got["y"], np.arange(4.0))
    # the recomputed run replaced the damaged file: the next rerun is served it, silently
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = StudyContext("x", tmp_path, {}).cached({"seed": 1}, _counting(calls))
    assert calls == [1, 1]
    np.testing.assert_array_equal(again["y"], np.arange(4.0))
