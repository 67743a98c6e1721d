"""``python -m studies list``, ``python -m studies show NAME`` and
``python -m studies run NAME [--out DIR] [--set key=value ...]`` (``run NAME --help`` lists its settings)."""

from __future__ import annotations

import argparse
import sys

from .registry import STUDIES, describe_study, run_study
from .settings import SettingError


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
        out = run_study(args.name, args.out, args.settings)
    except SettingError as err:
        print(f"python -m studies run {args.name}: {err}", file=sys.stderr)
        return 2
    print(f"{args.name}: wrote {out}/summary.json, {out}/report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
