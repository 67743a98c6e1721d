"""The block protocol: structure declared once, numeric work in pure kernels.

A block is an immutable description. Its constructor declares

* named input and output ports with their sizes,
* its state: none, continuous (``x' = f``) or discrete (``x[k+1] = g`` at sample hits),
* its numeric parameters (a flat float vector ``p`` with named slices), each
  with the check of its valid values (``Param``), applied at construction and
  at every override, and the offsets kernels read them at (``param_index``),
* direct feedthrough per (output, input) pair,
* optional delayed copies of its inputs (how ``Delay`` and ``WZOH`` see the past),
* an optional guard that stops a run when the block leaves its domain.

Its numeric work lives in static kernels with fixed signatures::

    output(t, x, u, p, y)       # writes the outputs into y
    derivative(t, x, u, p, dx)  # continuous state: writes x' into dx
    update(t, x, u, p, xn)      # discrete state: writes x[k+1] into xn
    guard(t, x, u, p) -> float  # 0.0 while valid, else a code in guard_messages

``u`` is the concatenation of the input ports in declaration order, followed by
the delayed copies. Kernels write into caller-owned arrays instead of returning
new ones so that a compiled step loop allocates nothing; they keep no Python
state and use only numpy features numba compiles, so the interpreted engine,
the python-control bridge and the numba compiler call the very same functions.
A block whose kernels need a Python object (a filterpy filter) sets
``python_only = True``: compiled runs call it in Python at its sample hits
if it is discrete with held outputs, and refuse it otherwise.

Kernels read a parameter by name, ``p[_LOWPASS.a]``, through a namedtuple of
offsets made by :func:`param_index` once per block class and declared as its
``param_index``; the constructor checks it against the parameters it declares.
numba compiles a global namedtuple's attributes as constants, so ``p[_LOWPASS.a]``
is the same machine code as ``p[0]``. :meth:`Block.evaluate` runs the kernels
once on new arrays (tests, docstrings, a quick look at a block).
"""

from __future__ import annotations

import copy
import keyword
from collections import namedtuple
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .validate import Check, finite_array, positive

__all__ = ["Block", "DelayedInput", "Param", "Port", "Relation", "param_index"]


def no_output(t, x, u, p, y):
    pass


def no_derivative(t, x, u, p, dx):
    pass


def no_update(t, x, u, p, xn):
    pass


@dataclass(frozen=True)
class Port:
    """A named port of ``size`` scalars."""

    name: str
    size: int = 1


@dataclass(frozen=True)
class DelayedInput:
    """A copy of input ``port`` delayed by ``delay`` seconds, ``initial`` before that."""

    port: str
    delay: float
    initial: float = 0.0


@dataclass(frozen=True)
class Param:
    """A parameter's declaration: its value, the check of its valid values and its unit.

    The block runs ``check(block, name, value)`` (a :class:`blocks.validate.Check`
    such as ``positive``) on the value at construction and on every override
    of the parameter (``simulate(params=...)``, batches, ``with_params``), so
    an override can set no value the constructor would refuse. A plain value
    in ``Block(params=...)`` is ``Param(value)``: every entry finite.

    Parameters
    ----------
    value : float or array_like
    check : Check
        Its valid values; ``check.valid`` says which in words.
    unit : str, optional
        Its unit, e.g. ``"s"``, ``"Ohm"``.
    structural : str, optional
        Why an override must keep the constructed value: the value shaped the
        block's structure (a state-space size, a delay length the buffers are
        sized from); it completes "sets ...".

    Examples
    --------
    >>> from blocks.validate import positive
    >>> blk = Block(outputs={"y": 1}, params={"a": Param(2.0, positive, unit="1/s")})
    >>> blk.param_checks["a"].valid, blk.param_units["a"]
    ('> 0', '1/s')
    >>> blk.with_params(a=-1.0)
    Traceback (most recent call last):
    ...
    ValueError: Block: parameter a must be > 0, got -1.0
    """

    value: object
    check: Check = finite_array
    unit: str | None = None
    structural: str | None = None


@dataclass(frozen=True)
class Relation:
    """A condition between parameters: ``holds(*values)`` of the parameters ``names``, ``valid`` in words.

    Checked, like each parameter's own check, at construction and after every
    override, e.g. ``Relation(("low", "high"), operator.le, "low <= high")``.
    """

    names: tuple[str, ...]
    holds: Callable[..., bool]
    valid: str


def param_index(block: str, *fields: str | tuple[str, int | None]) -> tuple:
    """The offsets of a block's parameters in ``p``: a namedtuple kernels index ``p`` with.

    Made once per block class at module level and declared as the class's
    ``param_index``; the constructor checks it against the parameters it
    declares, so a kernel reading ``p[_INDEX.name]`` reads parameter ``name``.
    numba compiles the attributes of a global namedtuple as constants: the
    compiled kernel is the one a literal offset gives.

    Parameters
    ----------
    block : str
        The block's name, for the namedtuple's name (``<block>Params``) and errors.
    *fields : str or (str, int or None)
        The parameters in the order the constructor declares them: a name
        takes one entry of ``p``, ``(name, size)`` takes ``size`` entries (a
        fixed-size array), ``(name, None)`` any number. A parameter after one
        of any size has no fixed offset: such a field ends the index, and the
        block reaches the parameters after it through a documented layout
        helper (:func:`blocks.linalg.unpack_ss`).

    Returns
    -------
    namedtuple of int
        ``index.name`` is the offset of parameter ``name`` (an array's first entry).

    Examples
    --------
    >>> _FILTER = param_index("Filter", "k", ("Q", 4), "R")
    >>> _FILTER
    FilterParams(k=0, Q=1, R=5)
    >>> import numpy as np; p = np.arange(6.0)
    >>> float(p[_FILTER.R]), p[_FILTER.Q : _FILTER.Q + 4].tolist()
    (5.0, [1.0, 2.0, 3.0, 4.0])
    """
    who = f"param_index({block!r})"
    names, sizes, offsets = [], [], []
    offset: int | None = 0
    for field in fields:
        name, size = (field, 1) if isinstance(field, str) else field
        if not isinstance(name, str) or not name.isidentifier() or name.startswith("_") or keyword.iskeyword(name):
            raise ValueError(f"{who}: {name!r} is not a parameter name (an identifier not starting with '_')")
        if name in names:
            raise ValueError(f"{who}: parameter {name!r} is named twice")
        if offset is None:
            raise ValueError(
                f"{who}: parameter {name!r} follows {names[-1]!r}, whose size varies, so it has no fixed offset; "
                f"end the index at {names[-1]!r}"
            )
        if size is not None and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
            raise ValueError(f"{who}: the size of {name!r} must be an integer >= 1 or None (any), got {size!r}")
        names.append(name)
        sizes.append(size)
        offsets.append(offset)
        offset = None if size is None else offset + size
    cls = namedtuple(f"{block}Params", names)
    cls._sizes = tuple(sizes)
    cls._fields_declared = (block, *fields)
    cls.__reduce__ = _remake_index  # the class is made here, not found by name: pickle remakes it
    return cls(*offsets)


def _remake_index(index) -> tuple:
    return (param_index, type(index)._fields_declared)


def _check_index(kind: str, index, slices: Mapping[str, slice]) -> None:
    """Raise ``TypeError`` unless ``index`` (:func:`param_index`) names the declared parameters at their offsets."""
    sizes = getattr(type(index), "_sizes", None)
    if sizes is None:
        raise TypeError(f"{kind}: param_index must be made by blocks.param_index, got {index!r}")
    declared = list(slices)
    named = list(index._fields)
    whole = len(named) == len(declared) or (sizes and sizes[-1] is None)
    if named != declared[: len(named)] or not whole:
        raise TypeError(
            f"{kind}: param_index names the parameters {named}, the constructor declares {declared}; "
            "they must agree in order (an index may end early only at a parameter of any size)"
        )
    for name, offset, size in zip(named, index, sizes):
        s = slices[name]
        if s.start != offset or (size is not None and s.stop - s.start != size):
            raise TypeError(
                f"{kind}: param_index puts parameter {name} at offset {offset}"
                + ("" if size is None else f" with {size} entries")
                + f", the constructor at {s.start} with {s.stop - s.start}"
            )


def _ports(kind: str, spec, block: str) -> tuple[Port, ...]:
    if isinstance(spec, Mapping):
        items = list(spec.items())
    else:
        items = [(name, 1) if isinstance(name, str) else tuple(name) for name in spec]
    ports = []
    for name, size in items:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"{block}: {kind} port name {name!r} must be an identifier")
        if int(size) != size or size < 1:
            raise ValueError(f"{block}: {kind} port {name!r} has size {size!r}; sizes are integers >= 1")
        ports.append(Port(name, int(size)))
    names = [p.name for p in ports]
    if len(set(names)) != len(names):
        raise ValueError(f"{block}: duplicate {kind} port names in {names}")
    return tuple(ports)


def _units(block: str, units: Mapping[str, str], ports: tuple[Port, ...]) -> dict[str, str]:
    names = [p.name for p in ports]
    for name, unit in units.items():
        if name not in names:
            raise ValueError(f"{block}: units name unknown port {name!r}; ports are {names}")
        if not isinstance(unit, str) or not unit:
            raise ValueError(f"{block}: the unit of port {name!r} must be a non-empty string, got {unit!r}")
    return dict(units)


class Block:
    """Base class of every leaf block.

    Subclasses call ``super().__init__`` with their structure and define the
    kernels they need as ``@staticmethod``. See ``docs/architecture.md``.

    Parameters
    ----------
    inputs, outputs : mapping name -> size, or sequence of names (size 1)
    params : mapping name -> Param, float or array, optional
        Numeric parameters, flattened in order into ``p``; a :class:`Param`
        declares the check of its valid values (a plain value: finite).
    relations : sequence of Relation, optional
        Conditions between parameters (``low <= high``).
    state : {"none", "continuous", "discrete"}
    x0 : array_like, optional
        Initial state; its length is the state size.
    sample_period : float or None
        Discrete blocks only; ``None`` means "at every integration step".
    feedthrough : bool or array_like of shape (n_outputs, n_inputs)
        Whether each output port depends directly on each input port.
    delays : sequence of DelayedInput
        Delayed input copies appended to ``u`` in this order.
    state_names : sequence of str, optional
    guard_messages : mapping code -> message, optional
        Why a nonzero ``guard`` code stops the run.
    hold_output : bool
        Discrete blocks only. True (the default): the output is computed at
        sample hits and held in between. False: the output kernel runs at every
        integration stage with the current discrete state (a sensor adding held
        noise to a continuous signal).
    param_index : namedtuple, optional
        The offsets the kernels read the parameters at (:func:`param_index`);
        the class's ``param_index`` by default (a :class:`blocks.Function`
        passes its function's). Checked against ``params``: the same names in
        the same order at the same offsets.
    units : mapping port name -> str, optional
        The unit of input and output ports (``{"q": "m"}``): shown in the block
        catalogue, and on the axes of :meth:`systems.Result.plot` for the
        outputs a run records.
    """

    python_only: ClassVar[bool] = False
    #: True when the kernels carry a periodic function of time explicitly (the
    #: probing signal): a Jacobian at one instant then means little, and the
    #: python-control bridge uses ``averaged()`` instead.
    time_periodic: ClassVar[bool] = False
    #: True when the kernels are linear in ``(x, u)``: the python-control
    #: bridge then exports the block as a ``StateSpace`` (its exact Jacobian).
    linear: ClassVar[bool] = False
    #: Where the kernels have kinks or jumps, in words completing "<kind> ...", e.g.
    #: ``"has kinks where an entry of u reaches lower or upper (y = clip(u, lower, upper))"``;
    #: None for kernels smooth wherever they run. The python-control bridge still finds such
    #: points numerically; its refusal to linearize at one quotes this explanation.
    nonsmooth: ClassVar[str | None] = None
    #: The offsets of the parameters in ``p`` that the kernels read (:func:`param_index`), or None.
    param_index: ClassVar[tuple | None] = None

    output: Callable = staticmethod(no_output)
    derivative: Callable = staticmethod(no_derivative)
    update: Callable = staticmethod(no_update)
    guard: Callable | None = None

    def __init__(
        self,
        *,
        inputs=(),
        outputs=(),
        params: Mapping[str, object] | None = None,
        state: str = "none",
        x0=None,
        sample_period: float | None = None,
        feedthrough=True,
        delays: Sequence[DelayedInput] = (),
        state_names: Sequence[str] | None = None,
        guard_messages: Mapping[int, str] | None = None,
        hold_output: bool = True,
        relations: Sequence[Relation] = (),
        param_index: tuple | None = None,
        units: Mapping[str, str] | None = None,
    ) -> None:
        kind = type(self).__name__
        self.inputs = _ports("input", inputs, kind)
        self.outputs = _ports("output", outputs, kind)
        self.port_units = _units(kind, units or {}, self.inputs + self.outputs)
        if state not in ("none", "continuous", "discrete"):
            raise ValueError(f"{kind}: state must be 'none', 'continuous' or 'discrete', got {state!r}")
        self.state_kind = state
        x0 = np.zeros(0) if x0 is None else np.atleast_1d(finite_array(kind, "x0", x0)).ravel()
        if state == "none" and x0.size:
            raise ValueError(f"{kind}: a stateless block takes no x0")
        if state == "continuous" and not x0.size:
            raise ValueError(f"{kind}: a continuous state needs x0 with at least one entry")
        self.x0 = finite_array(kind, "x0", x0)
        self.x0.setflags(write=False)
        if sample_period is not None:
            if state != "discrete":
                raise ValueError(f"{kind}: only discrete blocks take a sample period")
            sample_period = positive(kind, "sample_period", sample_period)
        self.sample_period = sample_period
        if state_names is None:
            state_names = [f"x{i}" for i in range(self.x0.size)] if self.x0.size > 1 else ["x"][: self.x0.size]
        if len(state_names) != self.x0.size:
            raise ValueError(f"{kind}: {len(state_names)} state names for {self.x0.size} states")
        self.state_names = tuple(state_names)

        self.param_names: tuple[str, ...] = ()
        self.param_slices: dict[str, slice] = {}
        self.param_shapes: dict[str, tuple[int, ...]] = {}
        #: Per parameter: its check (``.valid`` in words), unit, and why it is structural.
        self.param_checks: dict[str, Check] = {}
        self.param_units: dict[str, str | None] = {}
        self.param_structural: dict[str, str] = {}
        chunks = []
        offset = 0
        for name, decl in (params or {}).items():
            decl = decl if isinstance(decl, Param) else Param(decl)
            arr = finite_array(kind, name, decl.check(kind, name, decl.value))
            self.param_checks[name] = decl.check
            self.param_units[name] = decl.unit
            if decl.structural is not None:
                self.param_structural[name] = decl.structural
            self.param_shapes[name] = arr.shape
            self.param_slices[name] = slice(offset, offset + arr.size)
            offset += arr.size
            chunks.append(arr.ravel())
        self.param_names = tuple(self.param_shapes)
        if param_index is not None:
            self.param_index = param_index
        if self.param_index is not None:
            _check_index(kind, self.param_index, self.param_slices)
        self.p = np.concatenate(chunks) if chunks else np.zeros(0)
        self.p.setflags(write=False)
        for rel in relations:
            unknown = [n for n in rel.names if n not in self.param_slices]
            if unknown:
                raise ValueError(f"{kind}: relation {rel.valid!r} names unknown parameters {unknown}")
        self.relations = tuple(relations)
        self.check_relations(self.p)

        n_out, n_in = len(self.outputs), len(self.inputs)
        ft = np.broadcast_to(np.asarray(feedthrough, dtype=bool), (n_out, n_in)).copy()
        self.feedthrough = ft
        self.feedthrough.setflags(write=False)

        names = [p.name for p in self.inputs]
        checked = []
        for dl in delays:
            if dl.port not in names:
                raise ValueError(f"{kind}: delayed input names unknown port {dl.port!r}; inputs are {names}")
            if not np.isfinite(dl.delay) or dl.delay <= 0:
                raise ValueError(f"{kind}: delay must be a finite number > 0 s, got {dl.delay!r}")
            if not np.isfinite(dl.initial):
                raise ValueError(f"{kind}: delay initial value must be finite, got {dl.initial!r}")
            checked.append(DelayedInput(dl.port, float(dl.delay), float(dl.initial)))
        self.delays = tuple(checked)
        self.guard_messages = dict(guard_messages or {})
        if not hold_output and state != "discrete":
            raise ValueError(f"{kind}: hold_output=False applies to discrete blocks only")
        self.hold_output = bool(hold_output)

    # -- derived structure -------------------------------------------------
    @property
    def kind(self) -> str:
        return type(self).__name__

    @property
    def output_units(self) -> dict[str, str]:
        """The declared units of the output ports, by port name."""
        return {p.name: self.port_units[p.name] for p in self.outputs if p.name in self.port_units}

    @property
    def n_states(self) -> int:
        return self.x0.size

    @property
    def input_width(self) -> int:
        """Length of the kernel's ``u``: the ports, then the delayed copies."""
        return sum(p.size for p in self.inputs) + sum(self.input_port(d.port).size for d in self.delays)

    @property
    def output_width(self) -> int:
        return sum(p.size for p in self.outputs)

    def input_port(self, name: str) -> Port:
        for p in self.inputs:
            if p.name == name:
                return p
        raise KeyError(name)

    def output_port(self, name: str) -> Port:
        for p in self.outputs:
            if p.name == name:
                return p
        raise KeyError(name)

    def param(self, name: str) -> np.ndarray | float:
        """The value of parameter ``name`` in its declared shape."""
        v = self.p[self.param_slices[name]].reshape(self.param_shapes[name])
        return float(v) if v.shape == () else v.copy()

    def evaluate(self, t: float, x=None, u=None, p=None) -> tuple[np.ndarray, np.ndarray]:
        """Run the kernels once, on new arrays: the outputs and the state's derivative or next state.

        From the same ``x`` and ``u``: the outputs ``y`` (every output port,
        in order) and ``x'`` (a continuous state), ``x[k+1]`` (a discrete
        state, as at a sample hit) or an empty array (no state). Entries a
        kernel leaves unwritten are NaN.

        Parameters
        ----------
        t : float
            The time [s].
        x : array_like, optional
            The state; ``x0`` by default.
        u : array_like, optional
            The kernel's ``u``: the input ports in order, then the delayed
            copies (:attr:`input_width` entries); zeros by default.
        p : array_like, optional
            The parameter vector; the block's own ``p`` by default.

        Returns
        -------
        y : ndarray
        dx : ndarray
            ``x'``, ``x[k+1]`` or empty.

        Examples
        --------
        >>> from blocks import LowPass
        >>> y, dx = LowPass(2.0, x0=1.0).evaluate(0.0, u=[3.0])  # y = x, x' = a (u - x)
        >>> y.tolist(), dx.tolist()
        ([1.0], [4.0])
        """
        x = self._operand("x", x, self.x0, f"the block has {self.n_states} state(s)")
        u = self._operand(
            "u", u, np.zeros(self.input_width), f"its kernel u has {self.input_width} (the inputs, then delayed copies)"
        )
        p = self._operand("p", p, self.p, f"the block has {self.p.size} parameter entries")
        y = np.full(self.output_width, np.nan)
        dx = np.full(self.n_states, np.nan)
        self.output(t, x, u, p, y)
        if self.state_kind == "continuous":
            self.derivative(t, x, u, p, dx)
        elif dx.size:
            self.update(t, x, u, p, dx)
        return y, dx

    def _operand(self, name: str, value, default: np.ndarray, size_is: str) -> np.ndarray:
        """``value`` (``default`` if None) as a new flat float array of ``default``'s size for :meth:`evaluate`."""
        if value is None:
            return np.array(default, dtype=float)
        try:
            arr = np.array(value, dtype=float).ravel()
        except (TypeError, ValueError):
            raise TypeError(f"{self.kind}.evaluate: {name} must be real numbers, got {value!r}") from None
        if arr.size != default.size:
            raise ValueError(f"{self.kind}.evaluate: {name} has {arr.size} entries; {size_is}")
        return arr

    @property
    def period(self) -> float | None:
        """The period [s] of the explicit time dependence of a ``time_periodic`` block, else None."""
        return None

    def averaged(self) -> Block | None:
        """The first-order averaged surrogate of a time-periodic block, or None.

        The surrogate has the same ports and state size; the bridge linearizes
        it in place of this block when asked for an averaged model.
        """
        return None

    def continuous_equivalent(self, p: np.ndarray) -> tuple[Block, np.ndarray] | None:
        """A continuous-time stand-in for a discrete block with a state, or None.

        python-control cannot mix time bases, so the bridge replaces such a
        block by the returned block (same input and output widths) run with
        the returned parameters, derived from this block's parameters ``p``
        (per-run overrides included). Raise ``ValueError`` when ``p`` admits
        none. Stateless discrete blocks need none: their kernels are used as
        they are.
        """
        return None

    def check_param(self, name: str, value, who: str | None = None) -> np.ndarray:
        """``value`` as parameter ``name`` (flat) after the checks of its construction.

        Its size must be the declared one, and it must pass the parameter's
        declared check; errors name ``who`` (the block's kind by default), the
        parameter, the value and what is valid. Relations between parameters
        are :meth:`check_relations`' business.
        """
        who = who or self.kind
        arr = finite_array(who, name, value)
        shape = self.param_shapes[name]
        if arr.size != int(np.prod(shape)):
            raise ValueError(f"{who}: parameter {name} has {int(np.prod(shape))} entries, got {arr.size}")
        arr = arr.reshape(shape)
        return finite_array(who, name, self.param_checks[name](who, name, arr.item() if shape == () else arr)).ravel()

    def check_relations(self, p: np.ndarray, who: str | None = None) -> None:
        """Raise ``ValueError`` naming ``who`` when the parameter vector ``p`` breaks a declared relation."""
        for rel in self.relations:
            values = []
            for name in rel.names:
                v = p[self.param_slices[name]].reshape(self.param_shapes[name])
                values.append(v.item() if v.shape == () else v)
            if not rel.holds(*values):
                got = ", ".join(f"{n} = {v!r}" for n, v in zip(rel.names, values))
                raise ValueError(f"{who or self.kind}: parameters {got} must satisfy {rel.valid}")

    def structural_change(self, name: str) -> str | None:
        """Why parameter ``name`` must keep its constructed value (it completes "sets ..."), or None.

        Declared by ``Param(structural=...)``; a scalar equal to one of the
        block's delays counts as that delay's length, as the delay buffers are
        sized from it.
        """
        if name in self.param_structural:
            return self.param_structural[name]
        old = self.p[self.param_slices[name]]
        if self.delays and old.size == 1 and any(float(old[0]) == dl.delay for dl in self.delays):
            return "a delay length (the delay buffers are sized from the block's construction)"
        return None

    def with_params(self, **values) -> Block:
        """A copy with some parameters replaced (same shapes, the same checks as at construction).

        A structural parameter (:meth:`structural_change`) keeps its value.
        """
        new = copy.copy(self)
        p = self.p.copy()
        for name, value in values.items():
            if name not in self.param_slices:
                raise KeyError(f"{self.kind}: no parameter {name!r}; parameters are {list(self.param_names)}")
            v = self.check_param(name, value)
            s = self.param_slices[name]
            reason = None if np.array_equal(v, p[s]) else self.structural_change(name)
            if reason is not None:
                raise ValueError(
                    f"{self.kind}: parameter {name} sets {reason}; build the block with the new value instead"
                )
            p[s] = v
        self.check_relations(p)
        p.setflags(write=False)
        new.p = p
        return new

    def has_feedthrough(self) -> bool:
        return bool(self.feedthrough.any())

    def __repr__(self) -> str:
        ins = ", ".join(f"{p.name}[{p.size}]" for p in self.inputs)
        outs = ", ".join(f"{p.name}[{p.size}]" for p in self.outputs)
        return f"<{self.kind} ({ins}) -> ({outs}), state={self.state_kind}[{self.n_states}]>"
