"""Fill a compiled-loop cache once, for a cluster's workers that only read it: ``python -m systems.cache``.

::

    python -m systems.cache warm systems.maglev:paper_loop mode=sensorless noise=0.003
    python -m systems.cache check

``warm MODULE:BUILDER [NAME=VALUE ...]`` calls the builder with the options
(each value a Python literal, else the text), compiles the diagram it returns
(or each one of a list) into the cache folder (``--cache-dir``, else
``$LEVITAS_CACHE_DIR``, else ``~/.cache/levitas``) and checks the folder.
``check`` lists what makes the folder untrusted. Workers then set
``LEVITAS_CACHE_READONLY=1``: they load what ``warm`` wrote and never write; a
loop the cache does not hold they compile in memory, with one ``CacheWarning``.
See docs/compiler.md, "The trust model" and "A read-only cache".
"""

from __future__ import annotations

import argparse
import ast
import importlib
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from blocks import Block

from .compiler import (
    CACHE_ENV,
    READONLY_ENV,
    CompiledDiagram,
    UntrustedCacheError,
    cache_dir,
    cache_problems,
    cache_read_only,
    compile_diagram,
)
from .diagram import Diagram
from .schedule import Schedule

__all__ = ["builder", "main", "options", "warm"]


def builder(spec: str) -> Callable[..., object]:
    """The callable named ``spec``, written ``"package.module:name"``.

    Examples
    --------
    >>> builder("blocks:LowPass").__name__
    'LowPass'
    """
    module, sep, name = spec.partition(":")
    if not (sep and module and name):
        raise ValueError(f"builder {spec!r}: write it MODULE:NAME, e.g. systems.maglev:paper_loop")
    try:
        obj = importlib.import_module(module)
    except ImportError as err:
        raise ValueError(f"builder {spec!r}: cannot import {module!r} ({err})") from None
    for part in name.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"builder {spec!r}: {module}:{name} does not exist ({part!r} not found)") from None
    if not callable(obj):
        raise ValueError(f"builder {spec!r} is a {type(obj).__name__}, not a function returning a diagram")
    return obj


def options(items: Sequence[str]) -> dict[str, object]:
    """A builder's keyword arguments from ``NAME=VALUE`` items: each value a Python literal, else the text.

    Examples
    --------
    >>> options(["mode=sensorless", "noise=0.003", "observer=None"])
    {'mode': 'sensorless', 'noise': 0.003, 'observer': None}
    """
    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.isidentifier():
            raise ValueError(f"option {item!r}: write it NAME=VALUE, NAME a keyword argument of the builder")
        try:
            out[name] = ast.literal_eval(text)
        except (ValueError, SyntaxError):  # a bare word: the text itself
            out[name] = text
    return out


def _diagrams(spec: str, built: object) -> list[Diagram | Block | Schedule]:
    many = list(built) if isinstance(built, (list, tuple)) else [built]
    for d in many:
        if not isinstance(d, (Diagram, Block, Schedule)):
            raise ValueError(f"builder {spec!r} returned a {type(d).__name__}, not a Diagram or a Block (or a list)")
    return many


def warm(
    spec: str, opts: Mapping[str, object] | None = None, folder: str | Path | None = None
) -> list[CompiledDiagram]:
    """Compile what builder ``spec`` returns for ``opts`` into cache ``folder`` (``cache_dir()`` if None).

    Raises
    ------
    ValueError
        The cache is read-only (``$LEVITAS_CACHE_READONLY``), or a bad builder or option.
    UntrustedCacheError
        The folder, or an entry of it, may be written by others; names the fix.
    RuntimeError
        The loop could not be written to the folder.
    """
    if cache_read_only():
        raise ValueError(f"${READONLY_ENV} is set: warm writes the cache; run it with {READONLY_ENV}=0")
    build, kwargs = builder(spec), dict(opts or {})
    try:
        built = build(**kwargs)
    except TypeError as err:  # an option the builder does not take, most likely
        raise ValueError(f"builder {spec!r} with options {kwargs}: {err}") from err
    made = _diagrams(spec, built)
    old = os.environ.get(CACHE_ENV)
    if folder is not None:
        os.environ[CACHE_ENV] = str(Path(folder).expanduser())
    try:
        where = cache_dir()
        done = [compile_diagram(d) for d in made]
    finally:
        if old is None:
            os.environ.pop(CACHE_ENV, None)
        else:
            os.environ[CACHE_ENV] = old
    for cd in done:
        numba_files = Path(cd.step.stats.cache_path).glob(f"{cd.path.stem}.*.nbi") if cd.path else ()
        if cd.path is None or cd.path.parent != where or not any(numba_files):
            raise RuntimeError(
                f"{spec}: the loop {cd.key[:12]} was not written to {where} (see the CacheWarning above, or "
                "this process held it already: run `python -m systems.cache warm` in a process of its own)"
            )
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m systems.cache", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("warm", help="compile a builder's diagram(s) into the cache, for read-only workers")
    w.add_argument("builder", help="MODULE:NAME of a function returning a Diagram or Block (or a list of them)")
    w.add_argument("options", nargs="*", metavar="NAME=VALUE", help="keyword arguments of the builder")
    c = sub.add_parser("check", help="list what makes the cache folder untrusted")
    for p in (w, c):
        p.add_argument("--cache-dir", default=None, help=f"the cache folder (default ${CACHE_ENV}, ~/.cache/levitas)")
    args = ap.parse_args(argv)
    folder = Path(args.cache_dir).expanduser() if args.cache_dir else cache_dir()
    try:
        if args.cmd == "warm":
            start = time.perf_counter()
            done = warm(args.builder, options(args.options), folder)
            for cd in done:
                hit = sum(cd.step.stats.cache_hits.values()) > 0
                print(f"{args.builder}: {cd.path} ({'already there' if hit else 'compiled and written'})")
            print(f"warmed in {time.perf_counter() - start:.1f} s; workers: {CACHE_ENV}={folder} {READONLY_ENV}=1")
        problems = cache_problems(folder)
    except (ValueError, RuntimeError, UntrustedCacheError) as err:
        print(f"python -m systems.cache {args.cmd}: {err}", file=sys.stderr)
        return 1
    for text in problems:
        print(text, file=sys.stderr)
    if args.cmd == "check" and not problems:
        print(f"{folder}: owned by this user and writable by no one else")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
