"""Module-level computations for the sweep runner's tests: workers import them by name.

Each computation leaves a marker file in ``log`` (its case and the pid that computed it), so that a
test counts what was computed, where, and how often. ``python sweep_cases.py OUT LOG N JOBS DELAY``
runs a sweep of ``N`` cases (the client the interruption and concurrency tests start and kill).
"""

from __future__ import annotations

import os
import pickle
import sys
import time
import uuid
from pathlib import Path

import numpy as np


def mark(log: str | None, x: float) -> None:
    if log:
        Path(log).mkdir(parents=True, exist_ok=True)
        (Path(log) / f"{x:g}-{os.getpid()}-{uuid.uuid4().hex[:6]}").touch()


def square(x: float, delay: float = 0.0, log: str | None = None) -> dict:
    """``y = x^2`` after ``delay`` seconds, and the pid that computed it."""
    mark(log, x)
    time.sleep(delay)
    return {"y": np.array(x * x), "pid": np.array(os.getpid())}


def die_once(x: float, flag: str, log: str | None = None) -> dict:
    """Kills its worker process the first time (``flag`` not there yet), then computes ``x^2``."""
    if not os.path.exists(flag):
        Path(flag).touch()
        os._exit(3)
    return square(x, 0.0, log)


def fail(x: float) -> dict:
    raise ValueError(f"no value for x = {x}")


def unpickle_and_run(blob: bytes) -> list:
    """In a fresh process: the pickled cases unpickled, and run as a worker runs them."""
    from studies.sweep import run_chunk

    return run_chunk(pickle.loads(blob))


def computed(log: str | Path) -> dict[str, list[int]]:
    """Per case (``x`` as written), the pids that computed it."""
    out: dict[str, list[int]] = {}
    for f in Path(log).iterdir() if Path(log).exists() else []:
        x, pid, _ = f.name.split("-")
        out.setdefault(x, []).append(int(pid))
    return out


def cases(n: int, delay: float, log: str) -> list:
    from studies.sweep import Case

    return [
        Case({"x": float(x)}, square, {"x": float(x), "delay": delay, "log": log}, label=f"x={x}") for x in range(n)
    ]


def main(out: str, log: str, n: int, jobs: int, delay: float) -> None:
    from studies.sweep import Runner, run_cases

    with Runner(jobs=jobs) as runner:
        got = run_cases(cases(n, delay, log), out, runner, progress=False)
    assert [float(d["y"]) for d in got] == [float(x * x) for x in range(n)]
    print("done", flush=True)


if __name__ == "__main__":
    import sweep_cases  # the module, by name (a worker cannot import a script's functions)

    sweep_cases.main(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]))
