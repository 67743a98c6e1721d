"""Benchmark of the engines (issue 7): ratios against references measured in the same process.

``run(out_dir, **settings)`` measures and prints

* compiled against a hand-fused numba loop of the same equations and the same
  RK4, per step (target <= 2x), on the paper's state-feedback loop with the
  observer and the 3 mA noise (plant, probing, sensor, composed
  ``AdaptiveObserver``, IDA-PBC) over ``paper_t`` seconds at ``dt = eps / 300``;
  the fused loop is ``studies.fused_paper`` and agrees with the engine bit for
  bit (checked here on the run and in tests/studies/test_fused_paper.py).
  The same ratio on a generic ten-block chain written out in this file is kept
  as a secondary row;
* compiled against python-control's ``input_output_response`` per simulated
  second on the same chain without noise (target >= 1000x), built block for
  block with ``control.interconnect`` (the same diagram) and, as python-control's
  best case, as one hand-written ``nlsys``;
* the paper's loop (state feedback, current noise) at ``dt = eps / 300``:
  the compiled step cost, compiled against interpreted, and a batch of
  ``batch_runs`` seeds of ``batch_t`` seconds (target 256 x 4 s <= 60 s on
  2 cores; a smaller batch is extrapolated linearly in runs and steps);
* the interpreted engine's cost per rk4 step on the paper's loop (target
  <= 40 us) and on a 25-block generic diagram, with what bounds it: its kernel
  calls per step, their cost each, the step cost with every kernel a no-op,
  and the floor of that many calls of the cheapest kernel (:func:`interpreted_bound`);
* a cold compile and a warm start of the paper's loop, each in a fresh
  process (targets <= 15 s and <= 1 s),
* the sweep runner (:mod:`studies.sweep`) on ``sweep_runs`` runs of the
  sensorless loop of ``sweep_t`` seconds (256 x 4 s), in this process, on
  ``sweep_workers`` local processes and on a dask ``LocalCluster`` of as many
  workers: cases per second, the speed-up over this process (target >= 1.8x
  with 2 processes on 2 cores), and the overhead per case of each executor
  (trivial cases, one per task and as the sweep chunks them),
* the EKF loop (filterpy, a Python-only block) compiled, the filter run in
  Python at its sample hits, against interpreted and against its parts: the
  loop with a compiled stand-in of the filter plus the filter's own kernels
  (target <= 1.2x), and the cost of a hit itself (:func:`python_hits`),

and writes them to ``out_dir/bench.json``. Timings are the best of a few
repeats, a reference and what is held to it run alternately; on a shared
machine they move by tens of percent.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from blocks import (
    LTI,
    WZOH,
    Block,
    Constant,
    Delay,
    DiscreteLTI,
    Gain,
    GaussianNoise,
    HighPass,
    Integrator,
    LowPass,
    Product,
    Pulse,
    Sine,
    Step,
    Sum,
    UniformNoise,
    ZeroOrderHold,
)
from systems import Diagram, compiler
from systems.simulate import simulate

from .common import table
from .settings import Setting, Settings, positive, whole_steps

if TYPE_CHECKING:
    from .sweep import Runner

__all__ = ["chain", "generic25", "interpreted_bound", "measure", "run", "sweep_scaling"]


def check_settings(s: dict) -> None:
    """Every horizon a whole number of its steps."""
    dtp = s["eps"] / 300
    whole_steps(s["paper_t"], dtp, "setting 'paper_t' (with eps / 300)")
    whole_steps(s["batch_t"], dtp, "setting 'batch_t' (with eps / 300)")
    whole_steps(s["chain_t"], s["chain_dt"], "setting 'chain_t' (with chain_dt)")
    whole_steps(s["sweep_t"], SWEEP_DT, "setting 'sweep_t' (with dt = 1e-4 s)")
    whole_steps(s["ekf_t"], EKF_DT, "setting 'ekf_t' (with dt = 1e-4 s)")


SETTINGS = Settings(
    Setting("batch_runs", 256, "runs of the paper loop in the batch", check=positive),
    Setting("batch_t", 4.0, "simulated time of each batch run [s]", check=positive),
    Setting("eps", 1 / 300, "the paper loop runs at dt = eps / 300 [s]", check=positive),
    Setting("paper_t", 4.0, "the fused-against-compiled horizon of the paper loop [s]", check=positive),
    Setting("chain_t", 10.0, "simulated time of the 10-block chain [s]", check=positive),
    Setting("chain_dt", 1e-4, "the chain's step [s]", check=positive),
    Setting("repeats", 3, "each timing is the best of this many runs", check=positive),
    Setting("sweep_runs", 256, "runs of the sensorless loop in the sweep measurement", check=positive),
    Setting("sweep_t", 4.0, "simulated time of each sweep run [s] (dt = 1e-4 s)", check=positive),
    Setting("sweep_workers", 2, "local processes and dask workers of the sweep measurement", check=positive),
    Setting("sweep", True, "measure the sweep runner (section 6)"),
    Setting("ekf_t", 0.5, "simulated time of the EKF loop compiled with Python hits [s] (dt = 1e-4 s)", check=positive),
    check=check_settings,
)
#: Recording decimation of the fused-against-compiled paper runs (both record q and q_hat).
PAPER_RECORD_EVERY = 30
#: The sweep measurement's step [s] and trivial cases per overhead measurement.
SWEEP_DT, OVERHEAD_CASES = 1e-4, 200
#: The EKF loop's step [s] (its filter samples every 1 ms).
EKF_DT = 1e-4


def chain(noise: float = 0.05) -> Diagram:
    """Ten blocks: a sine plus noise through two low-passes, a high-pass, a gain and an integrator loop.

    Examples
    --------
    >>> len(chain().blocks)
    10
    """
    d = Diagram()
    d.add("src", Sine(1.0, 5.0))
    d.add("gn", GaussianNoise(noise, seed=1))
    d.add("sum", Sum("++"))
    d.add("lp1", LowPass(50.0))
    d.add("lp2", LowPass(20.0))
    d.add("hp", HighPass(5.0))
    d.add("g", Gain(3.0))
    d.add("sum2", Sum("+-"))
    d.add("kg", Gain(2.0))
    d.add("ig", Integrator(0.0))
    d.connect("src.y", "sum.u1")
    d.connect("gn.y", "sum.u2")
    d.connect("sum.y", "lp1.u")
    d.connect("lp1.y", "lp2.u")
    d.connect("lp2.y", "hp.u")
    d.connect("hp.y", "g.u")
    d.connect("g.y", "sum2.u1")
    d.connect("kg.y", "sum2.u2")
    d.connect("sum2.y", "ig.u")
    d.connect("ig.y", "kg.u")
    return d


def _fused():
    """The chain's RK4 loop written by hand: the reference a compiled diagram is held to."""
    from numba import njit

    from blocks.rng import standard_normal

    @njit(cache=False, nogil=True)
    def fused(n_steps, dt, std, out):
        x = np.zeros(4)
        xs = np.zeros(4)
        k = np.zeros((4, 4))
        a = (0.0, 0.5, 0.5, 1.0)
        b = (1.0 / 6.0, 2.0 / 6.0, 2.0 / 6.0, 1.0 / 6.0)
        for n in range(n_steps + 1):
            t = n * dt
            noise = std * standard_normal(1.0, float(n))
            for s in range(4):
                for i in range(4):
                    xs[i] = x[i] if s == 0 else x[i] + dt * a[s] * k[s - 1, i]
                ts = t + a[s] * dt
                u = math.sin(2.0 * math.pi * 5.0 * ts) + noise
                hp = 5.0 * (xs[1] - xs[2])
                k[s, 0] = 50.0 * (u - xs[0])
                k[s, 1] = 20.0 * (xs[0] - xs[1])
                k[s, 2] = hp
                k[s, 3] = 3.0 * hp - 2.0 * xs[3]
                if s == 0:
                    out[n] = xs[3]
                    if n == n_steps:
                        break
            if n < n_steps:
                for i in range(4):
                    x[i] += dt * (b[0] * k[0, i] + b[1] * k[1, i] + b[2] * k[2, i] + b[3] * k[3, i])
        return out

    return fused


def generic25() -> Diagram:
    """A 25-block generic diagram: sources, noise, filters, delays, two sample rates, LTI blocks, loops.

    Examples
    --------
    >>> from systems import Schedule
    >>> len(Schedule.build(generic25()).leaves)
    25
    """
    import control

    d = Diagram()
    for name, blk in [
        ("s1", Sine(1.0, 3.0)), ("s2", Sine(0.5, 50.0)), ("c", Constant(0.2)),
        ("gn", GaussianNoise(0.01, sample_period=0.001, seed=1)), ("sum1", Sum("+++-")),
        ("lp1", LowPass(40.0)), ("hp1", HighPass(2.0)), ("g1", Gain(3.0)), ("dl", Delay(0.01)), ("w", WZOH(0.02)),
        ("prod", Product(2)), ("zoh", ZeroOrderHold(0.005)),
        ("dlti", DiscreteLTI(control.tf([0.5], [1.0, -0.5], 0.005), 0.005)),
        ("lti", LTI(control.tf([1.0], [1.0, 2.0, 1.0]))), ("ig", Integrator(0.0)), ("k", Gain(-5.0)),
        ("sum2", Sum("+-")), ("un", UniformNoise(-0.01, 0.01, sample_period=0.002, seed=2)), ("step", Step(0.5)),
        ("sum3", Sum("+++")), ("lp2", LowPass(10.0)), ("lp3", LowPass(5.0)), ("g2", Gain(0.5)),
        ("pulse", Pulse(0.0, 1.0, 0.1)), ("prod2", Product(2)),
    ]:  # fmt: skip
        d.add(name, blk)
    for src, dst in [
        ("s1.y", "sum1.u1"), ("s2.y", "sum1.u2"), ("c.y", "sum1.u3"), ("gn.y", "sum1.u4"), ("sum1.y", "lp1.u"),
        ("lp1.y", "hp1.u"), ("hp1.y", "g1.u"), ("g1.y", "dl.u"), ("g1.y", "w.u"), ("dl.y", "prod.u1"),
        ("w.y", "prod.u2"), ("prod.y", "zoh.u"), ("zoh.y", "dlti.u"), ("dlti.y", "lti.u"), ("lti.y", "sum2.u1"),
        ("k.y", "sum2.u2"), ("sum2.y", "ig.u"), ("ig.y", "k.u"), ("ig.y", "sum3.u1"), ("un.y", "sum3.u2"),
        ("step.y", "sum3.u3"), ("sum3.y", "lp2.u"), ("lp2.y", "lp3.u"), ("lp3.y", "g2.u"), ("pulse.y", "prod2.u1"),
        ("g2.y", "prod2.u2"),
    ]:  # fmt: skip
        d.connect(src, dst)
    return d


def interpreted_bound(d: Diagram, steps: int, dt: float, repeats: int) -> dict:
    """What bounds the interpreted rk4 engine on ``d``: its kernel calls, their cost, and two floors.

    * ``calls_per_step``: Python kernel calls per step, counted;
    * ``us_per_call``: (full step - step with every kernel a no-op) / calls;
    * ``noop_us_per_step``: the step with every kernel a no-op (the engine's own work);
    * ``floor_us_per_step``: ``calls_per_step`` calls of the cheapest kernel there is,
      ``LowPass.derivative`` (``dx[0] = p[0] * (u[0] - x[0])``), on one-element numpy
      arrays, from a prebuilt list with nothing else in the loop: what any engine calling
      the blocks' kernels from Python pays at the least, whatever its own overhead.

    The blocks of ``d`` get instance attributes (counting wrappers, then
    no-ops) over their kernels for the measurement, removed afterwards.
    """
    from systems import Schedule

    blocks = [leaf.block for leaf in Schedule.build(d).leaves]
    kinds = [(b, k, k in vars(b), getattr(b, k)) for b in blocks for k in ("output", "derivative", "update", "guard")]
    kinds = [entry for entry in kinds if entry[3] is not None]
    calls = [0]

    def counting(fn):
        def wrapper(*args):
            calls[0] += 1
            return fn(*args)

        return wrapper

    def run():
        simulate(d, steps * dt, dt, method="rk4", engine="interpreted", record=[])

    t_full = _best(run, repeats) / steps
    try:
        for blk, kind, _, fn in kinds:
            setattr(blk, kind, counting(fn))
        run()
        per_step = calls[0] / (steps + 1)
        for blk, kind, _, _ in kinds:
            setattr(blk, kind, lambda *args: 0.0)
        t_noop = _best(run, repeats) / steps
    finally:
        for blk, kind, own, fn in kinds:
            if own:  # an instance attribute of its own (Function.output)
                setattr(blk, kind, fn)
            else:
                delattr(blk, kind)

    one = [np.zeros(1) for _ in range(4)]
    batch = [(LowPass.derivative, *one)] * round(per_step)

    def floor():
        for _ in range(200):
            for fn, x, u, p, dx in batch:
                fn(0.0, x, u, p, dx)

    return {
        "us_per_step": t_full * 1e6,
        "calls_per_step": per_step,
        "noop_us_per_step": t_noop * 1e6,
        "us_per_call": (t_full - t_noop) / per_step * 1e6,
        "floor_us_per_step": _best(floor, repeats) / 200 * 1e6,
    }


def _best(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_of(jobs: dict[str, Callable[[], Any]], repeats: int) -> tuple[dict[str, float], dict[str, Any]]:
    """Best CPU time of each job (this thread's), the jobs taking turns over ``repeats`` rounds, and what each returned last.

    CPU time, not wall time: on a shared machine a job preempted for a while is not charged for it.
    """
    best, last = dict.fromkeys(jobs, math.inf), {}
    for _ in range(repeats):
        for name, f in jobs.items():
            t0 = time.thread_time()
            last[name] = f()
            best[name] = min(best[name], time.thread_time() - t0)
    return best, last


def _best_pair(ref, fn, repeats: int) -> tuple[float, float, object, object]:
    """Best times of ``ref`` and ``fn`` run alternately, so a change of the machine's load hits both,
    and what each returned last (for the comparison of their results without another run)."""
    best, last = [math.inf, math.inf], [None, None]
    for _ in range(repeats):
        for i, f in enumerate((ref, fn)):
            t0 = time.perf_counter()
            last[i] = f()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best[0], best[1], last[0], last[1]


def _control_chain():
    import control

    def upd(t, x, u, params):
        uu = math.sin(2.0 * math.pi * 5.0 * t)
        hp = 5.0 * (x[1] - x[2])
        return [50.0 * (uu - x[0]), 20.0 * (x[0] - x[1]), hp, 3.0 * hp - 2.0 * x[3]]

    return control.nlsys(upd, lambda t, x, u, params: x[3:4], states=4, inputs=0, outputs=1)


def _control_blocks():
    """The noise-free chain block for block as a python-control interconnection, as a user would build it."""
    import control

    def static(name, f, n_in):
        return control.nlsys(None, lambda t, x, u, p: f(t, u), inputs=n_in, outputs=1, name=name)

    def dynamic(name, upd, out):
        return control.nlsys(
            lambda t, x, u, p: upd(x, u), lambda t, x, u, p: out(x, u), inputs=1, outputs=1, states=1, name=name
        )

    systems = [
        static("src", lambda t, u: [math.sin(2.0 * math.pi * 5.0 * t)], 0),
        dynamic("lp1", lambda x, u: [50.0 * (u[0] - x[0])], lambda x, u: [x[0]]),
        dynamic("lp2", lambda x, u: [20.0 * (u[0] - x[0])], lambda x, u: [x[0]]),
        dynamic("hp", lambda x, u: [5.0 * (u[0] - x[0])], lambda x, u: [5.0 * (u[0] - x[0])]),
        static("g", lambda t, u: [3.0 * u[0]], 1),
        static("kg", lambda t, u: [2.0 * u[0]], 1),
        static("sum2", lambda t, u: [u[0] - u[1]], 2),
        dynamic("ig", lambda x, u: [u[0]], lambda x, u: [x[0]]),
    ]
    conns = [
        ["lp1.u[0]", "src.y[0]"], ["lp2.u[0]", "lp1.y[0]"], ["hp.u[0]", "lp2.y[0]"], ["g.u[0]", "hp.y[0]"],
        ["sum2.u[0]", "g.y[0]"], ["sum2.u[1]", "kg.y[0]"], ["ig.u[0]", "sum2.y[0]"], ["kg.u[0]", "ig.y[0]"],
    ]  # fmt: skip
    return control.interconnect(systems, connections=conns, inplist=[], outlist=["ig.y[0]"])


CHILD = """
import json, time
t0 = time.perf_counter()
from systems import compiler
from systems.maglev.loops import paper_loop
loop = paper_loop("state-feedback", noise=0.003)
t1 = time.perf_counter()
state = compiler.status(loop)
cd = compiler.compile_diagram(loop)
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "compile_s": t2 - t1, "state": state}))
"""


def _compile_in_child(cache: str) -> dict:
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, **{compiler.CACHE_ENV: cache}, PYTHONPATH=root)
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(CHILD)], env=env, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(out_dir: str | Path, **settings) -> dict:
    """Measure the engines and return the headline numbers (also in ``out_dir/bench.json``).

    ``settings``: those of :data:`SETTINGS` (``python -m studies show bench``), checked there.
    """
    from systems.maglev.loops import paper_loop

    cfg = SETTINGS.resolve(settings, study="bench")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res: dict = {"settings": cfg}
    loop = paper_loop("state-feedback", noise=0.003)
    cl = compiler.compile_diagram(loop)
    res.update(fused_paper_ratio(cfg, loop, cl))
    res.update(fused_chain_ratio(cfg))
    res.update(control_speedup(cfg))
    res.update(paper_loop_costs(cfg, loop, cl))
    res.update(interpreted_costs(cfg))
    res.update(python_hits(cfg))
    res.update(compile_times())
    if cfg["sweep"]:
        res.update(sweep_scaling(cfg))
    targets = target_rows(res)
    print_summary(res, targets)
    (out / "bench.json").write_text(json.dumps(res, indent=2, default=str))
    res["targets"] = [{"what": label, "measured": value, "target": target} for label, value, target in targets]
    return res


def fused_paper_ratio(cfg: dict, loop, cl) -> dict:
    """1. Compiled against the hand-fused loop (:mod:`studies.fused_paper`), per step, on the paper's loop."""
    from .fused_paper import run_fused

    R, dtp, ev = int(cfg["repeats"]), float(cfg["eps"]) / 300, PAPER_RECORD_EVERY
    Tf = float(cfg["paper_t"])
    n_f = round(Tf / dtp)
    run_fused(loop, 100 * dtp, dtp, ev)  # compile the fused loop
    cl.simulate(100 * dtp, dtp, record=["q", "q_hat"], record_every=ev)
    t_pf, t_pc, (_, qf, qhf), rp = _best_pair(
        lambda: run_fused(loop, Tf, dtp, ev), lambda: cl.simulate(Tf, dtp, record=["q", "q_hat"], record_every=ev), R
    )
    return {
        "paper_fused_steps": n_f,
        "paper_fused_us_per_step": t_pf / n_f * 1e6,
        "paper_compiled_vs_fused_us_per_step": t_pc / n_f * 1e6,
        "paper_compiled_over_fused": t_pc / t_pf,
        "paper_fused_bitwise": bool(np.array_equal(qf, rp["q"]) and np.array_equal(qhf, rp["q_hat"])),
        "paper_fused_max_abs_diff": float(max(np.max(np.abs(qf - rp["q"])), np.max(np.abs(qhf - rp["q_hat"])))),
    }


def fused_chain_ratio(cfg: dict) -> dict:
    """1. The same ratio on the ten-block :func:`chain` (a secondary row)."""
    R, T, dt = int(cfg["repeats"]), float(cfg["chain_t"]), float(cfg["chain_dt"])
    cd = compiler.compile_diagram(chain())
    n = round(T / dt)
    fused = _fused()
    buf = np.zeros(n + 1)
    fused(10, dt, 0.05, buf)
    t_fused, t_comp, _, rc = _best_pair(lambda: fused(n, dt, 0.05, buf), lambda: cd.simulate(T, dt, record=["ig.y"]), R)
    return {
        "chain_fused_us_per_step": t_fused / n * 1e6,
        "chain_compiled_us_per_step": t_comp / n * 1e6,
        "compiled_over_fused": t_comp / t_fused,
        "chain_fused_max_rel_diff": float(np.max(np.abs(rc["ig.y"] - buf) / np.maximum(np.abs(buf), 1e-12))),
    }


def control_speedup(cfg: dict) -> dict:
    """2. Compiled against python-control per simulated second, on the noise-free chain."""
    import control

    R, T, dt = int(cfg["repeats"]), float(cfg["chain_t"]), float(cfg["chain_dt"])
    cq = compiler.compile_diagram(chain(noise=0.0))
    sys_ = _control_chain()
    Tc = 0.2
    t_ctl = _best(lambda: control.input_output_response(sys_, np.arange(0.0, Tc + dt / 2, dt), X0=np.zeros(4)), 1)
    t_cq = _best(lambda: cq.simulate(T, dt, record=["ig.y"]), R)
    blocks_sys = _control_blocks()
    Tb = 0.05
    t_blk = _best(lambda: control.input_output_response(blocks_sys, np.arange(0.0, Tb + dt / 2, dt), X0=np.zeros(4)), 1)
    return {
        "control_one_system_s_per_sim_s": t_ctl / Tc,
        "control_interconnect_s_per_sim_s": t_blk / Tb,
        "compiled_s_per_sim_s": t_cq / T,
        "compiled_over_control_speedup": (t_blk / Tb) / (t_cq / T),
        "compiled_over_control_one_system_speedup": (t_ctl / Tc) / (t_cq / T),
    }


def paper_loop_costs(cfg: dict, loop, cl) -> dict:
    """3. The paper's loop: the compiled step, compiled against interpreted, the interpreted bound, a batch."""
    from systems.batch import simulate_batch

    R, dtp = int(cfg["repeats"]), float(cfg["eps"]) / 300
    Tp = 0.5
    n_p = round(Tp / dtp)
    out = {"paper_compiled_us_per_step": _best(lambda: cl.simulate(Tp, dtp, record=["q", "q_hat"]), R) / n_p * 1e6}
    short = 0.01
    ri, rcl = simulate(loop, short, dtp, engine="interpreted"), cl.simulate(short, dtp)
    worst = 0.0
    for name in ri.signals:
        a, b = ri[name], rcl[name]
        if not np.array_equal(a, b):
            worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-300))))
    out["paper_compiled_vs_interpreted_max_rel"] = worst
    for key, value in interpreted_bound(loop, 300, dtp, R).items():
        out[f"paper_interpreted_{key}"] = value
    runs, tb = int(cfg["batch_runs"]), float(cfg["batch_t"])
    t0 = time.perf_counter()
    simulate_batch(loop, tb, dtp, seeds=range(runs), record=["q", "q_hat"], record_every=30, on_error="keep")
    t_batch = time.perf_counter() - t0
    out.update(batch_runs=runs, batch_t=tb, batch_s=t_batch)
    out["batch_256x4s_s_extrapolated"] = t_batch * (256 / runs) * (4.0 / tb)
    out["batch_threads"] = compiler._cpu_count()
    return out


def interpreted_costs(cfg: dict) -> dict:
    """4. The interpreted engine on the 25 generic blocks: euler, heun, and rk4 with its bound."""
    R, g25, steps, out = int(cfg["repeats"]), generic25(), 300, {}
    for method in ("euler", "heun"):  # rk4: in the bound below
        t = _best(lambda m=method: simulate(g25, steps * 1e-4, 1e-4, method=m, engine="interpreted", record=[]), R)
        out[f"interpreted25_{method}_us_per_step"] = t / steps * 1e6
    for key, value in interpreted_bound(g25, steps, 1e-4, R).items():
        out[f"interpreted25_rk4_{key}"] = value
    return out


class HeldStandIn(Block):
    """A compiled stand-in of a held discrete block: its ports and period, its outputs played from ``table``.

    Row ``m`` of ``table`` (hits x outputs) is held from hit ``m`` on, so the EKF loop with this in
    place of the filter, played the filter's own outputs, runs the same trajectory: the compiled loop
    without the EKF.
    """

    def __init__(self, like: Block, table: np.ndarray) -> None:
        super().__init__(
            inputs={p.name: p.size for p in like.inputs},
            outputs={p.name: p.size for p in like.outputs},
            params={"table": np.ascontiguousarray(table, dtype=float).ravel()},
            state="discrete",
            x0=[0.0],
            sample_period=like.sample_period,
            feedthrough=False,
        )

    @staticmethod
    def output(t, x, u, p, y):
        o = int(x[0]) * y.size
        for j in range(y.size):
            y[j] = p[o + j]

    @staticmethod
    def update(t, x, u, p, xn):
        xn[0] = x[0] + 1.0


class PythonStandIn(HeldStandIn):
    """:class:`HeldStandIn` run in Python (``python_only``): the cost of the Python hits themselves."""

    python_only = True


def _kernel_time(blk: Block, x: np.ndarray, u: np.ndarray, P: np.ndarray, reps: int) -> Callable[[], None]:
    """``reps`` calls of ``blk``'s output and update kernels, on copies of ``x``."""
    y, xn, x = np.zeros(sum(p.size for p in blk.outputs)), x.copy(), x.copy()

    def calls() -> None:
        for _ in range(reps):
            blk.output(0.0, x, u, P, y)
            blk.update(0.0, x, u, P, xn)

    return calls


def python_hits(cfg: dict) -> dict:
    """7. The EKF loop (a Python-only block) compiled with Python hits, against interpreted and the parts.

    The parts: the compiled loop with a compiled stand-in of the filter (:class:`HeldStandIn`, played
    the filter's outputs, so the same trajectory), and the filter's own output and update kernels,
    timed alone as many times as the run has hits, on the state of a run after 100 steps. The cost
    of a hit itself is the same loop with the stand-in run in Python (:class:`PythonStandIn`) against
    the compiled stand-in and the Python stand-in's kernels. CPU times, the jobs taking turns.
    """
    from systems.interpreted import advance
    from systems.maglev.kalman_loop import kalman_loop
    from systems.runtime import EngineState, Plan
    from systems.schedule import Schedule

    R, T, dt = int(cfg["repeats"]), float(cfg["ekf_t"]), EKF_DT
    loop = kalman_loop("ekf", noise=0.003, seed=3, noise_period=1e-4)
    kf = loop.blocks["obs"].blocks["kf"]
    n, period = round(T / dt), round(kf.sample_period / dt)
    cd = compiler.compile_diagram(loop)
    outs = [f"obs.kf.{p.name}" for p in kf.outputs]
    played = cd.simulate(T, dt, record=outs, record_every=period)
    table = np.column_stack([played[name].reshape(len(played), -1) for name in outs])
    loops = []
    for stand_in in (HeldStandIn, PythonStandIn):
        other = kalman_loop("ekf", noise=0.003, seed=3, noise_period=1e-4)
        other.blocks["obs"].blocks["kf"] = stand_in(kf, table)
        loops.append(other)
    rec = dict(record=["q", "q_hat"], record_every=10)
    cb, cp = (compiler.compile_diagram(d) for d in loops)
    # the filter's kernels and the Python stand-in's, on the state after a hundred steps
    sched = Schedule.build(loop)
    plan = Plan(sched, dt, "rk4", [], 1)
    state = advance(plan, sched.initial_params(), EngineState.initial(plan), 100)
    leaf = sched.leaf("obs.kf")
    u = np.zeros(leaf.u.stop - leaf.u.start)
    u[leaf.gather_dst - leaf.u.start] = state.sig[leaf.gather_src]  # its inputs there
    hits = n // period + 1
    reps = hits
    ekf_calls = _kernel_time(kf, state.xd[leaf.x], u, sched.initial_params()[leaf.p], reps)
    py_calls = _kernel_time(loops[1].blocks["obs"].blocks["kf"], np.zeros(1), u, table.ravel(), reps)
    jobs = {
        "bare": lambda: cb.simulate(T, dt, **rec),
        "hits": lambda: cd.simulate(T, dt, **rec),
        "python_stand_in": lambda: cp.simulate(T, dt, **rec),
        "ekf_kernels": ekf_calls,
        "py_kernels": py_calls,
        "interpreted": lambda: simulate(loop, T, dt, engine="interpreted", **rec),
    }
    for f in jobs.values():
        f()  # compiled, loaded, warmed
    best, last = _best_of(jobs, R)
    t_ekf, t_py = best["ekf_kernels"] / reps, best["py_kernels"] / reps
    parts = best["bare"] + hits * t_ekf
    return {
        "ekf_t": T,
        "ekf_steps": n,
        "ekf_hits": hits,
        "ekf_compiled_us_per_step": best["hits"] / n * 1e6,
        "ekf_interpreted_us_per_step": best["interpreted"] / n * 1e6,
        "ekf_interpreted_over_compiled": best["interpreted"] / best["hits"],
        "ekf_bare_compiled_us_per_step": best["bare"] / n * 1e6,
        "ekf_kernels_us_per_hit": t_ekf * 1e6,
        "ekf_compiled_over_parts": best["hits"] / parts,
        "ekf_overhead_us_per_hit": (best["hits"] - parts) / hits * 1e6,
        "python_stand_in_us_per_step": best["python_stand_in"] / n * 1e6,
        "python_stand_in_kernels_us_per_hit": t_py * 1e6,
        "python_hit_overhead_us": (best["python_stand_in"] - best["bare"] - hits * t_py) / hits * 1e6,
        "ekf_bitwise": bool(all(np.array_equal(last["interpreted"][k], last["hits"][k]) for k in rec["record"])),
        "ekf_stand_ins_same_trajectory": bool(
            np.array_equal(last["bare"]["q"], last["hits"]["q"])
            and np.array_equal(last["python_stand_in"]["q"], last["hits"]["q"])
        ),
    }


def compile_times() -> dict:
    """5. A cold compile and a warm start of the paper's loop, each in a fresh process."""
    with tempfile.TemporaryDirectory() as cache:
        cold = _compile_in_child(cache)
        warm = _compile_in_child(cache)
    return {
        "cold_compile_s": cold["compile_s"],
        "cold_state": cold["state"],
        "warm_start_s": warm["compile_s"],
        "warm_state": warm["state"],
        "import_s": warm["import_s"],
    }


def warm_worker(build: Callable[[], Any], hold: float) -> dict:
    """A sweep's warm-up case: compile the loop ``build()`` in this worker, then hold it ``hold`` seconds so
    that each worker of the pool takes one warm-up case."""
    from .common import warm_up

    warm_up(build(), "compiled")
    time.sleep(hold)
    return {"pid": np.array(os.getpid())}


def _sweep_cases(n: int, t: float, tag: str) -> list:
    from systems.maglev.sensorless_loop import sensorless_loop

    from .common import loop_case
    from .sweep import Builder

    return [
        loop_case(
            {"bench": tag, "seed": k},
            Builder.of(sensorless_loop, noise=0.003, noise_period=SWEEP_DT, seed=k),
            t,
            SWEEP_DT,
            ["q"],
            100,
            "compiled",
        )
        for k in range(n)
    ]


def _warm(runner: Runner, folder: Path) -> tuple[float, int]:
    """Start ``runner`` and compile the loop in each of its workers: the seconds it took and the workers warmed."""
    from systems.maglev.sensorless_loop import sensorless_loop

    from .sweep import Builder, Case, run_cases

    t0 = time.perf_counter()
    build = Builder.of(sensorless_loop, noise=0.003, noise_period=SWEEP_DT)
    warm = [Case({"warm": j}, warm_worker, {"build": build, "hold": 1.0}) for j in range(runner.workers)]
    pids = {int(d["pid"]) for d in run_cases(warm, folder, runner, progress=False, chunk=1)}
    return time.perf_counter() - t0, len(pids)


def _timed(runner: Runner, cases: list, folder: Path, chunk: int | None = None) -> float:
    from .sweep import run_cases

    t0 = time.perf_counter()
    run_cases(cases, folder, runner, progress=False, chunk=chunk)
    return time.perf_counter() - t0


def sweep_scaling(cfg: dict) -> dict:
    """6. The sweep runner on the sensorless loop: in this process, on local processes, on a dask LocalCluster.

    Each executor is started and warmed (the loop compiled in each worker) outside the timing, which then
    covers the sweep as a study runs it: chunks submitted, results returned, each case written to runs/.
    The executors take turns over ``repeats`` rounds (the best of each kept), so that a change of the
    machine's load hits all of them. The overheads are worker-milliseconds per trivial case
    (``demo_square``), one case per task and as a sweep chunks them.
    """
    from .sweep import Case, Runner, chunk_size, demo_square

    n, t, w, repeats = int(cfg["sweep_runs"]), float(cfg["sweep_t"]), int(cfg["sweep_workers"]), int(cfg["repeats"])
    out: dict = {"sweep_runs": n, "sweep_t": t, "sweep_workers": w, "sweep_cores": compiler._cpu_count()}
    out["sweep_repeats"] = repeats
    out["sweep_measured_at"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    out["sweep_load_average_before"] = os.getloadavg()[0]
    runners = {"in_process": Runner(jobs=0), "processes": Runner(jobs=w), "dask": Runner(dask="local", jobs=w)}
    trivial = [Case({"trivial": j}, demo_square, {"x": float(j)}) for j in range(OVERHEAD_CASES)]
    best: dict = {}
    with contextlib.ExitStack() as stack, tempfile.TemporaryDirectory() as tmp:
        for name, runner in runners.items():
            stack.enter_context(runner)
            out[f"sweep_{name}_start_s"], out[f"sweep_{name}_warmed_workers"] = _warm(runner, Path(tmp) / name)
        for r in range(repeats):
            for name, runner in runners.items():
                where = Path(tmp) / f"{name}{r}"
                timed = {
                    "wall_s": _timed(runner, _sweep_cases(n, t, "sweep"), where / "runs"),
                    "task": _timed(runner, trivial, where / "task", 1),
                    "case": _timed(runner, trivial, where / "case", chunk_size(OVERHEAD_CASES, runner.workers)),
                }
                for key, value in timed.items():
                    best[(name, key)] = min(best.get((name, key), math.inf), value)
        workers = {name: runner.workers for name, runner in runners.items()}
    for name in runners:
        out[f"sweep_{name}_wall_s"] = best[(name, "wall_s")]
        out[f"sweep_{name}_cases_per_s"] = n / best[(name, "wall_s")]
        for key in ("task", "case"):
            out[f"sweep_{name}_overhead_ms_per_{key}"] = best[(name, key)] * workers[name] / OVERHEAD_CASES * 1e3
    base = out["sweep_in_process_cases_per_s"]
    out["sweep_processes_speedup"] = out["sweep_processes_cases_per_s"] / base
    out["sweep_dask_speedup"] = out["sweep_dask_cases_per_s"] / base
    out["sweep_load_average_after"] = os.getloadavg()[0]
    return out


def target_rows(res: dict) -> list[tuple[str, float, str]]:
    """``(what, measured, target)`` of each headline number (target ``"-"``: none)."""
    return [
        ("compiled / hand-fused per step, paper loop", res["paper_compiled_over_fused"], "<= 2"),
        ("  ... on the 10-block chain", res["compiled_over_fused"], "-"),
        ("speed-up over python-control, block for block", res["compiled_over_control_speedup"], ">= 1000"),
        ("  ... over one hand-written python-control system", res["compiled_over_control_one_system_speedup"], "-"),
        ("256 runs x 4 s of the paper loop [s]", res["batch_256x4s_s_extrapolated"], "<= 60"),
        ("interpreted, paper loop, rk4 [us/step]", res["paper_interpreted_us_per_step"], "<= 40"),
        (
            "  ... its floor: its kernel calls at the cheapest kernel's cost",
            res["paper_interpreted_floor_us_per_step"],
            "-",
        ),
        ("  ... 25 generic blocks, rk4 [us/step]", res["interpreted25_rk4_us_per_step"], "-"),
        ("  ... 25 generic blocks, euler [us/step]", res["interpreted25_euler_us_per_step"], "-"),
        ("EKF loop compiled / (compiled without it + its kernels)", res["ekf_compiled_over_parts"], "<= 1.2"),
        ("  ... compiled with Python hits [us/step]", res["ekf_compiled_us_per_step"], "-"),
        ("  ... interpreted [us/step]", res["ekf_interpreted_us_per_step"], "-"),
        ("  ... its excess over the parts per hit [us]", res["ekf_overhead_us_per_hit"], "-"),
        ("  ... a hit itself (a Python stand-in) [us]", res["python_hit_overhead_us"], "-"),
        ("cold compile of the paper loop [s]", res["cold_compile_s"], "<= 15"),
        ("warm start of the paper loop [s]", res["warm_start_s"], "<= 1"),
        *sweep_rows(res),
    ]


def sweep_rows(res: dict) -> list[tuple[str, float, str]]:
    """The sweep measurement's rows of :func:`target_rows` (none when it did not run)."""
    if "sweep_in_process_cases_per_s" not in res:
        return []
    w = res["sweep_workers"]
    return [
        ("sweep, in this process [cases/s]", res["sweep_in_process_cases_per_s"], "-"),
        (
            f"sweep, {w} processes: speed-up over in-process",
            res["sweep_processes_speedup"],
            ">= 1.8" if w == 2 else "-",
        ),
        (f"sweep, dask LocalCluster of {w}: speed-up", res["sweep_dask_speedup"], "-"),
        ("  ... dask overhead per case, chunked [ms]", res["sweep_dask_overhead_ms_per_case"], "-"),
        ("  ... dask overhead per task (one case) [ms]", res["sweep_dask_overhead_ms_per_task"], "-"),
        ("  ... processes' overhead per task (one case) [ms]", res["sweep_processes_overhead_ms_per_task"], "-"),
    ]


def print_summary(res: dict, targets: list[tuple[str, float, str]]) -> None:
    for label, value, target in targets:
        print(f"{label:48s} {value:12.4g}   target {target}")
    for label, pre in (("paper loop", "paper_interpreted"), ("25 blocks", "interpreted25_rk4")):
        print(f"{'interpreted rk4, ' + label + ': kernel calls per step':48s} {res[pre + '_calls_per_step']:12.4g}")
        print(f"{'  ... us per kernel call':48s} {res[pre + '_us_per_call']:12.4g}")
        print(f"{'  ... every kernel a no-op [us/step]':48s} {res[pre + '_noop_us_per_step']:12.4g}")
    print(f"{'paper loop: hand-fused [us/step]':48s} {res['paper_fused_us_per_step']:12.4g}")
    print(f"{'paper loop: compiled [us/step]':48s} {res['paper_compiled_vs_fused_us_per_step']:12.4g}")
    print(f"{'paper loop: fused equals compiled bit for bit':48s} {str(res['paper_fused_bitwise']):>12s}")
    print(f"{'paper loop: compiled vs interpreted, max rel':48s} {res['paper_compiled_vs_interpreted_max_rel']:12.4g}")


def run(ctx) -> None:
    """The ``bench`` study: :func:`measure` with the context's settings, tabulated in the report."""
    res = measure(ctx.out, **{s.name: ctx.setting(s.name) for s in SETTINGS})
    ctx.headline.update({k: v for k, v in res.items() if k not in ("settings", "targets")})
    report(ctx, res)
    report_python_hits(ctx, res)
    report_sweep(ctx, res)


def report(ctx, res: dict) -> None:
    """``report.md``: the targets, which were met, and what bounds the two engines."""
    ctx.write(
        "All timings in one process on this machine; ratios are against reference runs in the same process "
        "(a hand-fused numba loop of the same equations and integration method, python-control's "
        "`input_output_response`). Shared cores make single timings move by tens of percent: compare ratios."
    )
    ctx.write(table(res["targets"]))
    met = [t["what"].strip() for t in res["targets"] if _met(t["measured"], t["target"]) is True]
    missed = [t["what"].strip() for t in res["targets"] if _met(t["measured"], t["target"]) is False]
    ctx.write(f"Met in this run: {'; '.join(met) or 'none'}. Missed: {'; '.join(missed) or 'none'}.")
    p = {k[len("paper_interpreted_") :]: v for k, v in res.items() if k.startswith("paper_interpreted_")}
    ctx.write(
        "The compiled loop (generator version 8, docs/compiler.md) passes no reference counts, marks its "
        "arrays noalias, addresses every port at a constant offset, generates stage 0 and the later stages "
        "apart (no branch on the stage inside them), skips outputs no block reads after stage 0 and divides "
        "no integers per step. On the paper loop what remains against the hand-fused loop is memory "
        "traffic: every output, input copy, stage state and derivative is stored into arrays the caller "
        "sees (`sig`, `ub`, `xs`, `kst`), where the fused loop keeps them in registers; it makes as many "
        "libm calls per step (docs/compiler.md, with the perf profile and the variants tried)."
    )
    ctx.write(
        f"The interpreted engine misses its target by construction. On the paper loop it makes "
        f"{p['calls_per_step']:.0f} Python kernel calls per rk4 step at {p['us_per_call']:.2f} us each, and "
        f"with every kernel a no-op its step still costs {p['noop_us_per_step']:.0f} us. The floor: the "
        f"same number of calls of the cheapest kernel in the library (`LowPass.derivative`, one multiply "
        f"and one subtract on one-element numpy arrays) from a prebuilt list, with nothing else in the "
        f"loop, take {p['floor_us_per_step']:.0f} us. An engine that calls the blocks' numpy kernels from "
        "Python cannot go below that, however little it does itself; long runs belong to the compiled "
        'engine (`engine="auto"` picks it).'
    )


def report_python_hits(ctx, res: dict) -> None:
    """The EKF loop's paragraph: compiled with Python hits, against interpreted and against its parts."""
    ctx.write(
        f"## Python-only blocks in compiled runs\n\nThe EKF loop (`systems.maglev.kalman_loop`, filterpy's EKF at "
        f"1 kHz, dt = {EKF_DT:g} s, {res['ekf_t']:g} s: {res['ekf_steps']} steps, {res['ekf_hits']} hits) compiled, "
        f"the filter run in Python at its hits: {res['ekf_compiled_us_per_step']:.1f} us/step, against "
        f"{res['ekf_interpreted_us_per_step']:.0f} interpreted ({res['ekf_interpreted_over_compiled']:.1f}x; "
        f"bitwise equal: {res['ekf_bitwise']}). Its parts: the loop with a compiled stand-in of the filter "
        f"{res['ekf_bare_compiled_us_per_step']:.2f} us/step, the filter's kernels "
        f"{res['ekf_kernels_us_per_hit']:.0f} us per hit; the run takes {res['ekf_compiled_over_parts']:.2f} times "
        f"their sum (target <= 1.2). A hit itself (the stand-in run in Python) costs "
        f"{res['python_hit_overhead_us']:.1f} us beyond its kernels: two returns from the loop and the repeated "
        "stage-0 prefix. CPU times, the jobs taking turns."
    )


def report_sweep(ctx, res: dict) -> None:
    """The sweep measurement's paragraph: what ran, when, on how loaded a machine."""
    if "sweep_in_process_cases_per_s" not in res:
        return
    w, n, t = res["sweep_workers"], res["sweep_runs"], res["sweep_t"]
    rows = [
        {
            "executor": name,
            "cases/s": res[f"sweep_{key}_cases_per_s"],
            "wall [s]": res[f"sweep_{key}_wall_s"],
            "speed-up": res[f"sweep_{key}_cases_per_s"] / res["sweep_in_process_cases_per_s"],
            "start + warm-up [s]": res[f"sweep_{key}_start_s"],
            "overhead per task [ms]": res[f"sweep_{key}_overhead_ms_per_task"],
            "overhead per case, chunked [ms]": res[f"sweep_{key}_overhead_ms_per_case"],
        }
        for name, key in (
            ("this process", "in_process"),
            (f"{w} processes", "processes"),
            (f"dask, {w} workers", "dask"),
        )
    ]
    ctx.write(
        f"## The sweep runner\n\n{n} runs of the sensorless loop of {t:g} s (dt = {SWEEP_DT:g} s, compiled, 3 mA "
        f"noise, seeds 0..{n - 1}) through `studies.sweep`, each case written to runs/ by the client, on "
        f"{res['sweep_cores']} cores, measured {res['sweep_measured_at']} (load average "
        f"{res['sweep_load_average_before']:.2f} before, {res['sweep_load_average_after']:.2f} after: other work "
        "on the machine takes cores from the workers). Each executor was started and its workers warmed (the "
        f"loop compiled in each) before the timing; the executors took turns over {res['sweep_repeats']} rounds, "
        "the best of each kept. The overheads are worker-milliseconds per trivial case, one "
        "case per task and chunked as a sweep chunks them.\n\n" + table(rows)
    )


def _met(value: float, target: str) -> bool | None:
    """Whether ``value`` meets a target written ``"<= x"`` or ``">= x"``; None for no target."""
    op, _, bound = target.partition(" ")
    if op == "<=":
        return value <= float(bound)
    if op == ">=":
        return value >= float(bound)
    return None
