"""``python -m studies list``, ``python -m studies show NAME`` and
``python -m studies run NAME [--out DIR] [--set key=value ...] [--jobs N | --dask ADDRESS|local] [--fresh]``
(``run NAME --help`` lists its settings)."""

from __future__ import annotations

import argparse
import signal
import sys

from .registry import STUDIES, describe_study, run_study
from .settings import SettingError
from .sweep import Runner


class _StudyHelp(argparse.Action):
    """``run NAME --help``: the command's help, then the study's settings."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help="show this help and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        parser.print_help()
        name = getattr(namespace, "name", None)
        if name:
            print("\n" + describe_study(name))
        parser.exit()


def _terminated(signum, frame) -> None:
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list the studies")
    show = sub.add_parser("show", help="what one study does and its settings")
    show.add_argument("name")
    run = sub.add_parser("run", help="run one study", add_help=False)
    run.add_argument("-h", "--help", action=_StudyHelp)
    run.add_argument("name")
    run.add_argument("--out", default=None, help="output folder (default results/NAME)")
    run.add_argument(
        "--set", dest="settings", action="append", default=[], metavar="KEY=VALUE", help="a setting (see `show NAME`)"
    )
    run.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="local worker processes (default: one per core; 0 or 1: in this process); with --dask local, its workers",
    )
    run.add_argument(
        "--dask", default=None, metavar="ADDRESS", help="run the cases on a dask scheduler's cluster, or 'local'"
    )
    run.add_argument("--fresh", action="store_true", help="recompute every run, even those kept in OUT/runs")
    run.add_argument("--chunk", type=int, default=None, metavar="N", help="cases per task (default: automatic)")
    run.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    args = ap.parse_args(argv)
    if args.cmd == "list":
        width = max(map(len, STUDIES))
        for name, (_, text) in STUDIES.items():
            print(f"{name:<{width}}  {text}")
        return 0
    if args.cmd == "show":
        print(describe_study(args.name))
        return 0
    try:
        Runner(jobs=args.jobs, dask=args.dask)  # the options checked before anything runs
    except ValueError as err:
        run.error(str(err))
    if args.chunk is not None and args.chunk < 1:
        run.error(f"--chunk must be >= 1 case per task, got {args.chunk}")
    # a terminated run unwinds like an interrupted one: its claims are given up and its workers stopped
    before = signal.signal(signal.SIGTERM, _terminated)
    try:
        out = run_study(
            args.name,
            args.out,
            args.settings,
            jobs=args.jobs,
            dask=args.dask,
            fresh=args.fresh,
            chunk=args.chunk,
            progress=args.progress,
        )
    except SettingError as err:
        print(f"python -m studies run {args.name}: {err}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, before)
    print(f"{args.name}: wrote {out}/summary.json, {out}/report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
