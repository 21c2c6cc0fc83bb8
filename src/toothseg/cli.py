"""Command line: thin. Parse arguments, call the API, print, map errors to exit codes.

Each subcommand is one ``_cmd_*`` function plus its block in ``_parser``. Bad input
(:class:`toothseg.errors.InputError`, unreadable files) prints one line on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import InputError

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="toothseg", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    # --- demo -----------------------------------------------------------------
    d = sub.add_parser("demo", help="generate a synthetic arch, write its labelled PLY and a picture")
    d.add_argument("--out", type=Path, default=Path("demo_out"))
    d.set_defaults(func=_cmd_demo)

    # --- evaluate -------------------------------------------------------------
    e = sub.add_parser(
        "evaluate",
        help="compare a predicted labelling with ground truth on the same mesh (accuracy, IoU, DCD, TSA/TLA/TIR)",
    )
    e.add_argument("pred", type=Path, help="predicted labels: PLY with face 'label', or OBJ + Teeth3DS JSON")
    e.add_argument("gt", type=Path, help="ground-truth labels on the same mesh (same formats)")
    e.add_argument("--json", action="store_true", help="print JSON (nan/inf as null) instead of tables")
    e.set_defaults(func=_cmd_evaluate)

    return p


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    for path in run_demo(args.out):
        print(path)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .metrics import evaluate_files, report_tables, to_json

    result = evaluate_files(args.pred, args.gt)
    if args.json:
        print(to_json(result))
    else:
        from rich.console import Console

        console = Console()
        for table in report_tables(result):
            console.print(table)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"toothseg: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as e:
        print(f"toothseg: error: {e.strerror}: {e.filename}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("toothseg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
