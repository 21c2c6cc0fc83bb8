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

    return p


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    for path in run_demo(args.out):
        print(path)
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
