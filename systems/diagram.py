"""``Diagram``: blocks wired by named ports; a diagram with exposed ports nests as a block."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Union

from blocks import Block
from blocks.base import Port

from .errors import DiagramError, suggest

Element = Union[Block, "Diagram"]


def split_address(addr: str, role: str = "a signal address") -> tuple[str, str | None]:
    """``("block", "port")`` of ``"block.port"``, ``("block", None)`` of ``"block"``.

    ``role`` names the argument in the error, e.g. ``"connect destination"``.
    """
    if not isinstance(addr, str):
        several = " (pass several as separate arguments)" if isinstance(addr, (list, tuple)) else ""
        raise DiagramError(
            f"{role} must be a string 'block.port' (or 'block' when it has one such port), "
            f"got {addr!r} ({type(addr).__name__}){several}"
        )
    if not all(addr.split(".")):
        raise DiagramError(f"{role} {addr!r} must be 'block.port' (or 'block' when it has one such port)")
    head, _, port = addr.rpartition(".")
    return (head, port) if head else (port, None)


_ELEMENT = re.compile(r"^([A-Za-z_]\w*)\[(\d+)\]$")


def split_element(port: str, addr: str | None = None) -> tuple[str, int | None]:
    """``("y", 1)`` of ``"y[1]"`` (entry 1 of port ``y``), ``("y", None)`` of ``"y"``; ``addr`` names it in errors.

    Examples
    --------
    >>> split_element("y[1]"), split_element("y")
    (('y', 1), ('y', None))
    >>> split_element("y[-1]")
    Traceback (most recent call last):
    ...
    systems.errors.DiagramError: 'y[-1]' must select one entry of a port by a whole number from 0, as 'y[1]'
    """
    if "[" not in port and "]" not in port:
        return port, None
    m = _ELEMENT.match(port)
    if m is None:
        raise DiagramError(f"{addr or port!r} must select one entry of a port by a whole number from 0, as 'y[1]'")
    return m.group(1), int(m.group(2))


def _check_identifier(what: str, name: object) -> None:
    if not isinstance(name, str):
        raise DiagramError(
            f"{what} must be an identifier string (letters, digits, _; no dots), got {name!r} ({type(name).__name__})"
        )
    if not name.isidentifier():
        raise DiagramError(f"{what} {name!r} must be an identifier (letters, digits, _; no dots)")


def _path_to(diagram: Diagram, target: Diagram) -> list[str] | None:
    """The names from ``diagram`` down to ``target`` inside it (``["b", "a"]`` for ``diagram.b.a``), or None."""
    seen: set[int] = set()

    def search(d: Diagram) -> list[str] | None:
        seen.add(id(d))
        for name, b in d.blocks.items():
            if b is target:
                return [name]
            if isinstance(b, Diagram) and id(b) not in seen:
                below = search(b)
                if below is not None:
                    return [name, *below]
        return None

    return search(diagram)


class Diagram:
    """A composition of named blocks and sub-diagrams.

    Signals are addressed as ``"block.port"``; a nested diagram's exposed ports
    as ``"sub.name"``, or deeper, ``"outer.sub.block.port"`` for recording.

    Examples
    --------
    >>> from blocks import Sine, Delay
    >>> d = Diagram()
    >>> _ = d.add("src", Sine(amplitude=1.0, frequency=5.0))
    >>> _ = d.add("lag", Delay(0.01))
    >>> d.connect("src.y", "lag.u")
    """

    def __init__(self) -> None:
        self.blocks: dict[str, Element] = {}
        self.connections: list[tuple[str, str]] = []  # (source output, destination input)
        self.exposed_inputs: dict[str, list[str]] = {}
        self.exposed_outputs: dict[str, str] = {}
        self._fed: dict[str, str] = {}

    # -- structure shared with Block ---------------------------------------
    @property
    def kind(self) -> str:
        return type(self).__name__

    @property
    def inputs(self) -> tuple[Port, ...]:
        return tuple(Port(n, self._input_size(t[0])) for n, t in self.exposed_inputs.items())

    @property
    def outputs(self) -> tuple[Port, ...]:
        return tuple(Port(n, self._output_size(s)) for n, s in self.exposed_outputs.items())

    def input_port(self, name: str) -> Port:
        if name not in self.exposed_inputs:
            raise DiagramError(f"diagram has no exposed input {name!r}{suggest(str(name), self.exposed_inputs)}")
        return Port(name, self._input_size(self.exposed_inputs[name][0]))

    def output_port(self, name: str) -> Port:
        if name not in self.exposed_outputs:
            raise DiagramError(f"diagram has no exposed output {name!r}{suggest(str(name), self.exposed_outputs)}")
        return Port(name, self._output_size(self.exposed_outputs[name]))

    # -- building ----------------------------------------------------------
    def add(self, name: str, block: Element) -> Element:
        """Add ``block`` under ``name`` and return it."""
        _check_identifier("block name", name)
        if name in self.blocks:
            raise DiagramError(f"duplicate block name {name!r}: already a {self.blocks[name].kind}")
        if not isinstance(block, (Block, Diagram)):
            raise DiagramError(f"block {name!r} must be a Block or a Diagram, got {type(block).__name__}")
        if block is self:
            raise DiagramError(f"diagram cannot contain itself as {name!r}")
        if isinstance(block, Diagram):
            path = _path_to(block, self)
            if path is not None:
                raise DiagramError(
                    f"diagram nests itself: {' -> '.join(['(this diagram)', name, *path])}, which is this diagram; "
                    f"a diagram cannot contain itself, directly or through its sub-diagrams"
                )
        self.blocks[name] = block
        return block

    def connect(self, source: str, *destinations: str) -> None:
        """Feed output ``source`` ("block.port") to each input in ``destinations``."""
        if not destinations:
            raise DiagramError(f"connect({source!r}) needs at least one destination input")
        _, src_port = self._locate(source, "output", "connect source")
        src = f"{split_address(source)[0]}.{src_port}"
        size = self._output_size(src)
        checked: list[str] = []  # all destinations are checked before any is wired
        for dst in destinations:
            dst_block, dst_port = self._locate(dst, "input", "connect destination")
            dst = f"{split_address(dst)[0]}.{dst_port}"
            dsize = dst_block.input_port(dst_port).size
            if dsize != size:
                raise DiagramError(f"size mismatch: {src} has size {size}, {dst} has size {dsize}")
            if dst in self._fed or dst in checked:
                raise DiagramError(f"input {dst} is fed twice: from {self._fed.get(dst, src)} and from {src}")
            if any(dst in targets for targets in self.exposed_inputs.values()):
                raise DiagramError(f"input {dst} is already fed by an exposed input of this diagram")
            checked.append(dst)
        for dst in checked:
            self._fed[dst] = src
            self.connections.append((src, dst))

    def expose_input(self, name: str, *targets: str) -> None:
        """Make ``name`` an input of this diagram feeding each of ``targets``."""
        _check_identifier("exposed input name", name)
        if not targets:
            raise DiagramError(f"expose_input({name!r}) needs at least one target 'block.port'")
        entries = list(self.exposed_inputs.get(name, []))  # committed once every target is checked
        for target in targets:
            blk, port = self._locate(target, "input", f"expose_input({name!r}) target")
            target = f"{split_address(target)[0]}.{port}"
            size = blk.input_port(port).size
            if entries and self._input_size(entries[0]) != size:
                raise DiagramError(
                    f"exposed input {name!r}: {target} has size {size}, {entries[0]} has {self._input_size(entries[0])}"
                )
            if target in self._fed:
                raise DiagramError(f"input {target} is already fed by {self._fed[target]}")
            if target in entries or any(target in t for t in self.exposed_inputs.values()):
                raise DiagramError(f"input {target} is already exposed")
            entries.append(target)
        self.exposed_inputs[name] = entries

    def expose_output(self, name: str, source: str) -> None:
        """Make output ``source`` visible as ``name`` from outside this diagram."""
        _check_identifier("exposed output name", name)
        if name in self.exposed_outputs:
            raise DiagramError(f"output {name!r} is already exposed as {self.exposed_outputs[name]}")
        blk, port = self._locate(source, "output", f"expose_output({name!r}) source")
        self.exposed_outputs[name] = f"{split_address(source)[0]}.{port}"

    # -- lookups -----------------------------------------------------------
    def _locate(self, addr: str, direction: str, role: str) -> tuple[Element, str]:
        """The element and port named by ``addr`` (a direct child's port); ``role`` names the argument.

        An output may be one entry of a vector port, ``"c.y[1]"``: the port
        returned is then ``"y[1]"``.
        """
        head, port = split_address(addr, role)
        if "." in head:
            raise DiagramError(
                f"{addr!r}: connect direct children only ('block.port'); expose the inner port of {head.split('.')[0]!r}"
            )
        if head not in self.blocks and "[" in head:
            raise DiagramError(f"{addr!r}: an entry is selected on a named port, as 'block.port[1]'")
        if head not in self.blocks:
            raise DiagramError(f"unknown block {head!r} in {addr!r}{suggest(head, self.blocks)}")
        if port is not None and split_element(port, addr)[1] is not None:
            return self._locate_element(addr, head, port, direction, role)
        blk = self.blocks[head]
        ins = [p.name for p in blk.inputs]
        outs = [p.name for p in blk.outputs]
        mine, other = (outs, ins) if direction == "output" else (ins, outs)
        if port is None:
            if len(mine) == 1:
                return blk, mine[0]
            raise DiagramError(f"{addr!r}: block {head!r} ({blk.kind}) has {direction}s {mine}; name one")
        if port not in mine:
            if port in other:
                raise DiagramError(
                    f"{addr!r} is an {'input' if direction == 'output' else 'output'} of {head!r} ({blk.kind}); "
                    f"connect an output to an input"
                )
            raise DiagramError(f"unknown {direction} port {port!r} of block {head!r} ({blk.kind}){suggest(port, mine)}")
        return blk, port

    def _locate_element(self, addr: str, head: str, port: str, direction: str, role: str) -> tuple[Element, str]:
        """``_locate`` of ``"c.y[1]"``: an entry of an output port, in range."""
        base, i = split_element(port, addr)
        if direction == "input":
            raise DiagramError(
                f"{role} {addr!r} selects an entry of an input; an input is fed whole: connect a whole output "
                "to it (a Mux joins scalars into a vector)"
            )
        blk, _ = self._locate(f"{head}.{base}", direction, role)
        size = blk.output_port(base).size
        if i >= size:
            raise DiagramError(
                f"{addr!r}: output {head}.{base} has {size} entr{'y' if size == 1 else 'ies'} (0 .. {size - 1})"
            )
        return blk, port

    def _input_size(self, addr: str) -> int:
        head, port = split_address(addr)
        return self.blocks[head].input_port(port).size

    def _output_size(self, addr: str) -> int:
        head, port = split_address(addr)
        base, i = split_element(port)
        return 1 if i is not None else self.blocks[head].output_port(base).size

    # -- seeing it (systems.drawing) -------------------------------------------------------
    def describe(self) -> str:
        """A text table of the diagram; ``print(diagram)`` prints it.

        Its blocks (kind, ports with sizes, state, sample period, delays,
        feedthrough), connections and exposed ports, nested diagrams after it.
        """
        from .drawing import describe

        return describe(self)

    def to_dot(self) -> str:
        """Graphviz ``dot`` text of the diagram: blocks as records with their ports, nested diagrams as clusters."""
        from .drawing import to_dot

        return to_dot(self)

    def draw(self, path: str | Path | None = None, *, renderer: str = "auto", title: str | None = None):
        """A block-diagram picture, written to ``path`` (``.svg``, ``.png``, ``.pdf``) if given (``drawing.draw``).

        Drawn by Graphviz's ``dot`` when it is on the PATH and a file is
        asked for, else by matplotlib as a layered layout: blocks as boxes with
        their name, class and ports, signal names on the arrows, nested
        diagrams as clusters, state, sample periods and feedthrough marked.
        Returns the matplotlib Figure (None when ``dot`` drew the file).
        """
        from .drawing import draw

        return draw(self, path, renderer=renderer, title=title)

    def __str__(self) -> str:
        return self.describe()

    def __repr__(self) -> str:
        return f"<Diagram: {len(self.blocks)} blocks, inputs {list(self.exposed_inputs)}, outputs {list(self.exposed_outputs)}>"
