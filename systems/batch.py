"""Batch runs: many parameter sets, noise seeds or initial states of one diagram in one call, in parallel.

Every run has its own states, buffers and noise streams and goes through the
same compiled step loop a single run does, so run ``r`` of a batch equals
``simulate`` with that run's parameters, bit for bit. Runs are spread over a
thread pool: the step loop releases the GIL, so this is as parallel as a
``prange`` over runs, without compiling a second, parallel copy of the loop
(which costs as much again as the loop itself; see ``docs/compiler.md``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from blocks.rng import sample_bits
from blocks.validate import Within, integer

from . import interpreted
from .diagram import Diagram
from .errors import SimulationError
from .result import Result
from .runtime import Plan, make_result, parameters, plan_run, record_buffer, run_outcome, start_state
from .schedule import Schedule
from .simulate import check_engine, choose_engine, feed_inputs, python_hits

__all__ = ["run_seed", "seed_params", "simulate_batch"]

_SEED64 = integer("an integer in [0, 2**64)", Within(0, 2**64, high_open=True))


def run_seed(seed: int, block_seed: int) -> int:
    """The seed a noise block with its own seed ``block_seed`` gets in the batch run seeded ``seed``.

    ``mix(mix(seed) + (block_seed + 1) * golden) >> 11`` with the SplitMix64
    finalizer ``mix``: deterministic, in ``[0, 2**53)`` as noise seeds must
    be, and different for blocks with different own seeds, so two noise blocks
    of one run stay independent. Pass it as a parameter override to replay one
    run of a batch with ``simulate``.

    Examples
    --------
    >>> run_seed(7, 0) == run_seed(7, 0) != run_seed(7, 1)
    True
    >>> 0 <= run_seed(2**40, 3) < 2**53
    True
    """
    seed, block_seed = (_SEED64("run_seed", name, v) for name, v in (("seed", seed), ("block_seed", block_seed)))
    return sample_bits(seed, block_seed)  # sample block_seed of stream seed: the library's one mix


def seed_params(diagram: Diagram | Schedule, seed: int, params: Mapping | None = None) -> dict[str, float]:
    """Overrides setting every parameter named ``seed`` as ``simulate_batch(seeds=[seed])`` does.

    The block's own seed is taken after ``params`` are applied.

    Examples
    --------
    >>> from blocks import GaussianNoise
    >>> seed_params(GaussianNoise(1.0, seed=4), 11) == {"block.seed": float(run_seed(11, 4))}
    True
    """
    sched = diagram if isinstance(diagram, Schedule) else Schedule.build(diagram)
    P = parameters(sched, params)
    out = {}
    for addr, s in _seed_slots(sched):
        out[addr] = float(run_seed(seed, int(P[s])))
    return out


def _seed_slots(sched: Schedule) -> list[tuple[str, int]]:
    slots = []
    for leaf in sched.leaves:
        if "seed" in leaf.block.param_slices:
            s = leaf.block.param_slices["seed"]
            if s.stop - s.start == 1:
                slots.append((f"{leaf.name}.seed", leaf.p.start + s.start))
    return slots


def _rows(what: str, spec) -> list[Mapping] | None:
    """The per-run mappings of ``params=`` or ``x0=``: a list of mappings, or a mapping of per-run sequences."""
    if spec is None:
        return None
    if isinstance(spec, Mapping):
        sizes = {len(v) if isinstance(v, Sequence | np.ndarray) and not isinstance(v, str) else -1
                 for v in spec.values()}  # fmt: skip
        if -1 in sizes:
            bad = next(k for k, v in spec.items() if not isinstance(v, Sequence | np.ndarray) or isinstance(v, str))
            raise TypeError(f"{what}: {bad!r} must list one value per run, got {spec[bad]!r}")
        if len(sizes) > 1:
            raise ValueError(f"{what}: every value must list one entry per run, got lengths {sorted(sizes)}")
        n = sizes.pop() if sizes else None
        return None if n is None else [{k: v[r] for k, v in spec.items()} for r in range(n)]
    if isinstance(spec, Sequence) and not isinstance(spec, str):
        return list(spec)
    raise TypeError(f"{what} must be a list of mappings or a mapping of per-run sequences, got {type(spec).__name__}")


def _runs(sched: Schedule, params, seeds, x0=None) -> tuple[np.ndarray, list | None]:
    """The parameter matrix, one row per run, and each run's start states (``runtime.start_state``) or None."""
    rows, starts = _rows("params", params), _rows("x0", x0)
    if seeds is not None:
        seeds = [_SEED64("simulate_batch", f"seeds[{r}]", s) for r, s in enumerate(seeds)]
    counts = {k: len(v) for k, v in (("parameter sets", rows), ("seeds", seeds), ("x0 sets", starts)) if v is not None}
    if not counts:
        raise ValueError("simulate_batch needs params=[...], seeds=[...] or x0=[...] to define the runs")
    if len(set(counts.values())) > 1:
        listing = ", ".join(f"{n} {k}" for k, n in counts.items())
        raise ValueError(f"{listing}: give one of each per run")
    R = next(iter(counts.values()))
    if R < 1:
        raise ValueError("simulate_batch needs at least one run")
    Ps = np.empty((R, sched.n_params))
    slots = _seed_slots(sched)
    X0s = None if starts is None else []
    for r in range(R):
        try:
            Ps[r] = parameters(sched, rows[r] if rows is not None else None)
            if X0s is not None:
                X0s.append(start_state(sched, starts[r]))
        except (TypeError, ValueError) as err:  # DiagramError too: the same error, naming the run
            raise type(err)(f"run {r}: {err}") from None
        if seeds is not None:
            for _addr, i in slots:
                Ps[r, i] = float(run_seed(seeds[r], int(Ps[r, i])))
    return Ps, X0s


def _stack(plan: Plan, rec: np.ndarray, results: list[Result], errors: dict[int, str], seeds) -> Result:
    """One Result over the runs, whose signals view the batch record ``rec`` (runs, samples, values).

    Samples after a failed run's last one are NaN.
    """
    n = max(len(res) for res in results)
    for r, res in enumerate(results):
        rec[r, len(res) : n] = np.nan
    longest = max(results, key=len)
    info = dict(longest.info, runs=len(results), seeds=seeds, errors=errors)
    info.pop("run", None)
    info.pop("seed", None)
    return make_result(plan, rec, n, info)


def simulate_batch(
    diagram: Diagram,
    t_final: float,
    dt: float,
    *,
    params: Sequence[Mapping[str, object]] | Mapping[str, Sequence] | None = None,
    seeds: Sequence[int] | None = None,
    x0: Sequence[Mapping[str, object]] | Mapping[str, Sequence] | None = None,
    inputs: Mapping[str, object] | None = None,
    interpolate: bool | Mapping[str, bool] = True,
    method: str = "rk4",
    record: Sequence[str] | None = None,
    record_every: int = 1,
    progress: bool = False,
    stack: bool = False,
    on_error: str = "raise",
    engine: str = "compiled",
    threads: int | None = None,
) -> list[Result] | Result:
    """Run ``diagram`` once per parameter set, seed or initial state, in parallel, each with its own state and noise.

    Parameters
    ----------
    diagram : Diagram or Block
    t_final, dt, method, record, record_every
        As in ``simulate``; shared by every run.
    params : list of mappings, or mapping of sequences, optional
        Per-run overrides: ``[{"ctrl.kp": 1.0}, {"ctrl.kp": 2.0}]`` or
        ``{"ctrl.kp": [1.0, 2.0]}``.
    seeds : list of int, optional
        Per-run seeds: every parameter named ``seed`` becomes
        ``run_seed(seeds[r], own seed)``. With ``params`` too, one seed per set.
    x0 : list of mappings, or mapping of sequences, optional
        Per-run initial states, as ``params``: ``{"i.x": [0.0, 1.0, 2.0]}``
        (see ``simulate``); with ``params`` or ``seeds`` too, one per run.
    inputs, interpolate
        As in ``simulate``; the same input signals for every run, unless
        ``params`` sweeps their samples: ``{"inputs.r.values": [u0, u1]}``
        (each of the same length as the given one).
    progress : bool
        A tqdm bar over runs.
    stack : bool
        Return one Result whose signals have a leading run axis, NaN after a
        failed run's last sample, instead of a list.
    on_error : {"raise", "keep"}
        ``"raise"``: raise the SimulationError of the first failed run (its
        ``run`` attribute is the index, ``results`` every run's Result).
        ``"keep"``: keep the partial Result, with ``info["error"]``.
    engine : {"compiled", "auto", "interpreted"}
        ``"compiled"`` runs the compiled step loop, ``threads`` runs at a time;
        ``"interpreted"`` loops over single interpreted runs (same results);
        ``"auto"`` compiles unless the batch is too short to pay for it.
    threads : int, optional
        Parallel runs; the CPUs available by default.

    Returns
    -------
    list of Result, or Result
        Run ``r`` has ``info["run"] = r``.

    Examples
    --------
    >>> from blocks import GaussianNoise
    >>> res = simulate_batch(GaussianNoise(1.0), 0.01, 1e-3, seeds=[1, 2], engine="interpreted")
    >>> len(res), bool(res[0]["block.y"][3] != res[1]["block.y"][3])
    (2, True)
    """
    check_engine(engine)
    if on_error not in ("raise", "keep"):
        raise ValueError(f"on_error must be 'raise' or 'keep', got {on_error!r}")
    if inputs is not None:
        diagram = feed_inputs(diagram, inputs, t_final, dt, method, interpolate)
    plan = plan_run(diagram, t_final, dt, method, record, record_every)
    n_steps = plan.n_steps
    Ps, X0s = _runs(plan.sched, params, seeds, x0)
    rec = record_buffer(plan, n_steps, Ps.shape[0])  # every run's record, checked before any run
    runs = Ps.shape[0]
    compiled = choose_engine(plan.sched, n_steps * plan.method.stages * runs, engine, python_hits(plan, n_steps) * runs)
    if compiled is not None:
        outcomes = compiled.run_batch(plan, Ps, n_steps, progress, threads, rec, X0s)
    else:
        starts = X0s or [None] * len(Ps)
        outcomes = [
            run_outcome(lambda r=r: interpreted.run(plan, Ps[r], n_steps, False, rec[r], starts[r]), r)
            for r in range(len(Ps))
        ]
    results, errors, first = [], {}, None
    for r, out in enumerate(outcomes):
        if isinstance(out, SimulationError):
            out.run = r
            part = out.result
            part.info.update(error=str(out), error_t=out.t, error_block=out.block, error_port=out.port)
            errors[r] = str(out)
            first = out if first is None else first
            results.append(part)
        else:
            results.append(out)
    seed_list = None if seeds is None else [int(s) for s in seeds]
    if seed_list is not None:
        for res, s in zip(results, seed_list):
            res.info["seed"] = s
    if first is not None and on_error == "raise":
        first.results = results
        raise first
    return _stack(plan, rec, results, errors, seed_list) if stack else results
