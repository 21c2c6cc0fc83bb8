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

    # --- synth ----------------------------------------------------------------
    y = sub.add_parser("synth", help="write a procedural dental arch with exact face labels (PLY)")
    y.add_argument("out", type=Path, help="output PLY (face property 'label' = FDI, 0 = gingiva)")
    y.add_argument("--jaw", choices=("upper", "lower"), default="upper")
    y.add_argument("--faces", type=int, default=20000, help="target face count (5k-500k typical)")
    y.add_argument("--seed", type=int, default=0)
    y.add_argument("--missing", default="", help="comma-separated FDI numbers of absent teeth, e.g. 16,25")
    y.add_argument("--base", action="store_true", help="plaster cast: closed with a flat base (else open scan border)")
    y.add_argument("--third-molars", action="store_true", help="add the third molars")
    y.add_argument("--eruption", type=float, default=1.0, help="visible fraction of the third molars' crowns (0-1]")
    y.add_argument("--crowding", type=float, default=0.0, help="0-1: rotated, displaced, overlapping teeth")
    y.add_argument("--contact", type=float, default=0.0, help="0-1: how tightly neighbouring crowns touch")
    y.add_argument("--noise", type=float, default=0.0, help="scan noise sd along z, mm")
    y.add_argument("--bubbles", type=int, default=0, help="number of air-bubble beads")
    y.add_argument("--attachments", type=int, default=0, help="number of teeth with a bonded attachment")
    y.add_argument("--png", type=Path, default=None, help="also write an occlusal picture here")
    y.set_defaults(func=_cmd_synth)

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


def _cmd_synth(args: argparse.Namespace) -> int:
    from .io import write_ply
    from .synth import make_arch

    try:
        missing = tuple(int(m) for m in args.missing.split(",") if m.strip())
    except ValueError:
        raise InputError(f"--missing must be comma-separated FDI numbers, not {args.missing!r}") from None
    arch = make_arch(
        jaw=args.jaw, n_faces=args.faces, seed=args.seed, missing=missing, third_molars=args.third_molars,
        base=args.base, crowding=args.crowding, noise=args.noise, bubbles=args.bubbles,
        attachments=args.attachments, contact=args.contact, third_molar_eruption=args.eruption,
    )
    print(write_ply(args.out, arch.mesh, arch.labels))
    if args.png is not None:
        from .render import render_occlusal

        print(render_occlusal(arch.mesh, arch.labels, args.png, f"synthetic {args.jaw} arch, seed {args.seed}"))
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
