"""Command line: thin. Parse arguments, call the API, print, map errors to exit codes.

Each subcommand is one ``_cmd_*`` function plus its block in ``_parser``. Bad input (bad
arguments, :class:`toothseg.errors.InputError`, files that cannot be opened or written) prints
one line ``toothseg: error: ...`` on stderr and exits 2; an unexpected error prints one line
with a hint to rerun with ``--debug``, which shows its traceback, and exits 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NoReturn

from .errors import DEBUG_HINT, InputError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one :class:`InputError` line, like any bad input."""

    def error(self, message: str) -> NoReturn:
        raise InputError(f"{message} (see `{self.prog} --help`)")


def _positive(text: str) -> int:
    """argparse type: a whole number of at least 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, not {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {n}")
    return n


class _Version(argparse.Action):
    """``--version``: print the installed package's version and exit (looked up only when asked)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print the version and exit")

    def __call__(self, parser: argparse.ArgumentParser, *args) -> NoReturn:
        from . import __version__

        print(f"{parser.prog} {__version__}")
        parser.exit()


def _millimetres(text: str) -> float:
    """argparse type: a finite distance of at least 0 (mm)."""
    try:
        mm = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a distance in mm, not {text!r}") from None
    if not 0 <= mm < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite distance of at least 0, not {text}")
    return mm


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="toothseg", description=__doc__.splitlines()[0])
    debug_help = "show the traceback of an unexpected error"
    p.add_argument("--debug", action="store_true", help=debug_help)
    p.add_argument("--version", action=_Version)
    sub = p.add_subparsers(dest="command", required=True)

    # --- demo -----------------------------------------------------------------
    d = sub.add_parser("demo", help="segment a synthetic arch end to end: labelled PLY, JSON, pictures, scores")
    d.add_argument("--out", type=Path, default=Path("demo_out"))
    d.set_defaults(func=_cmd_demo)

    # --- synth ----------------------------------------------------------------
    y = sub.add_parser("synth", help="write a procedural dental arch with exact face labels (PLY, OBJ + JSON, STL, OFF)")
    y.add_argument("out", type=Path, help="output mesh, format by suffix: PLY (face property 'label' = FDI, "
                                          "0 = gingiva), OBJ (labels in a Teeth3DS JSON beside it), STL or OFF (no labels)")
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
    e.add_argument("--border-band", type=_millimetres, default=0.5, metavar="MM",
                   help="also report teeth/gingiva accuracy with the faces within MM of the ground-truth tooth "
                        "border left out (teeth_gingiva_accuracy_border_band; default 0.5, 0: none left out)")
    e.set_defaults(func=_cmd_evaluate)

    # --- train ----------------------------------------------------------------
    t = sub.add_parser("train", help="train TGCNN + TTCNN (or a Table 3 variant) on the shared scans' train split")
    t.add_argument("--data", type=Path, required=True, action="append",
                   help="shared data folder (manifest.csv with splits), or a folder reviewed with toothseg review "
                        "(its scans marked reviewed in summary.csv are train scans, source 'reviewed'); repeatable")
    t.add_argument("--out", type=Path, required=True, help="model directory to write (checkpoints, weights, meta.json)")
    t.add_argument("--variant", default="nn",
                   help="nn (default: the bundled model's recipe, MLP hierarchy), two-level (the paper's CNNs), "
                        "guo, guo-coord or wlf")
    t.add_argument("--epochs", type=_positive, default=None, help="maximum epochs per network (default: per task)")
    t.add_argument("--faces-per-scan", type=_positive, default=1500, help="faces drawn per training scan and epoch")
    t.add_argument("--cache", type=Path, default=None,
                   help="feature cache folder (default: $TOOTHSEG_FEATURE_CACHE, else ~/.cache/toothseg/features)")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoints in --out")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--sources", nargs="+", default=None, metavar="SOURCE",
                   help="train and select on these manifest sources only (default: all; the source-transfer "
                        "protocol leaves one out)")
    t.add_argument("--augment", nargs="+", default=[], choices=["trim", "density", "atypical", "partial"], metavar="NAME",
                   help="add a variant of every train scan with its features recomputed: trim (gingiva cut "
                        "2-10 mm closer to the teeth), density (re-simplified to 0.5-1x its faces), atypical (premolars "
                        "extracted with the spaces closed, or a tooth missing), partial (a quadrant, segment or run of 2-8 teeth "
                        "cut through the gingiva; the crown network sees those crops' crowns too); default none")
    t.add_argument("--no-feature-augment", action="store_true",
                   help="train without the feature-space augmentation (mirror, frame error, scale, noise): the ablation")
    t.add_argument("--drop-blocks", nargs="+", default=[], metavar="BLOCK",
                   help="train the face networks without these feature blocks (CUR PCA SC AGD SDF DMS SI COORD; "
                        "COORD, the face's position, is the paper's ablation); segmenting with the model then skips "
                        "computing them")
    t.add_argument("--crown-epochs", type=_positive, default=30, help="epochs of the crown network (default 30)")
    t.add_argument("--only-crowns", action="store_true",
                   help="keep the face networks already in --out; refit the chain model and train the crown network")
    t.set_defaults(func=_cmd_train)

    # --- features -------------------------------------------------------------
    f = sub.add_parser("features", help="compute the 600 per-face features (Sec. 4.2) of meshes into a cache folder")
    f.add_argument("inputs", nargs="+", type=Path, metavar="IN", help="mesh files (PLY, OBJ, STL, OFF)")
    f.add_argument("--out", type=Path, required=True, help="cache folder: <mesh sha1>.npy per mesh, index.csv")
    f.add_argument("--workers", type=_positive, default=1, help="parallel processes (default 1)")
    f.add_argument("--no-orient", action="store_true", help="inputs are already in the canonical frame")
    f.add_argument("--normalizer", type=Path, default=None,
                   help="also fit per-dimension mean/std on these inputs (give a training split) and save it (.npz)")
    f.set_defaults(func=_cmd_features)

    # --- orient ---------------------------------------------------------------
    o = sub.add_parser("orient", help="canonical frame (Sec. 4.1) and upper/lower of scans, one line each")
    o.add_argument("inputs", nargs="+", type=Path, metavar="IN", help="mesh files (PLY, OBJ, STL, OFF)")
    o.add_argument("--jaw", choices=("auto", "upper", "lower"), default="auto",
                   help="auto (default) detects it from the geometry; a given jaw always wins")
    o.set_defaults(func=_cmd_orient)

    # --- segment --------------------------------------------------------------
    s = sub.add_parser("segment", help="label every face of scans as gingiva or an FDI tooth; writes PLY + Teeth3DS JSON")
    s.add_argument("inputs", nargs="+", type=Path, metavar="INPUT", help="scans (STL, OBJ, PLY, OFF) or folders of scans")
    s.add_argument("-o", "--out", type=Path, required=True,
                   help="output folder: STEM.ply and STEM.json per input; with folder inputs also summary.csv (resumes)")
    s.add_argument("--jaw", choices=("auto", "upper", "lower"), default="auto",
                   help="auto (default) detects it from the geometry; a given jaw always wins")
    s.add_argument("--model", type=Path, default=None,
                   help="model directory, or a bundled one: default (MLP hierarchy) or two-level (the paper's CNNs)")
    s.add_argument("--render", action="store_true",
                   help="also write STEM.png: occlusal, frontal and side views, FDI colours, low confidence hatched")
    s.add_argument("--viewer", action="store_true",
                   help="also write STEM.html: interactive 3D view (offline), hover shows FDI and confidence, "
                        "legend hides/shows teeth")
    s.add_argument("--tooth-meshes", action="store_true",
                   help="also write OUT/STEM_teeth/STEM_FDI.EXT per tooth and STEM_gingiva.EXT: their faces of the "
                        "input, in its coordinates")
    s.add_argument("--mesh-format", choices=("ply", "stl", "obj"), default="ply",
                   help="format of --tooth-meshes (default ply; stl is what CAD and aligner software import)")
    s.add_argument("--report", action="store_true",
                   help="also write OUT/STEM_report.html (picture, odontogram, measurements, space analysis, "
                        "confidence; self-contained) and OUT/index.html")
    s.add_argument("--recursive", action="store_true", help="folder inputs: also their sub-folders (mirrored in OUT)")
    s.add_argument("--workers", type=_positive, default=1, help="parallel processes (default 1: in this process)")
    s.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local (default) process pool, or dask: a Dask distributed cluster (needs --scheduler)")
    s.add_argument("--scheduler", default=None, help="Dask scheduler address, e.g. tcp://host:8786")
    s.set_defaults(func=_cmd_segment)

    # --- measure --------------------------------------------------------------
    m = sub.add_parser("measure", help="tooth widths, space analysis and Bolton ratios of labelled scans "
                                       "(a ground truth, a corrected output)")
    m.add_argument("inputs", nargs="+", type=Path, metavar="LABELLED",
                   help="labelled meshes: PLY with face 'label' (e.g. toothseg segment's output), or OBJ + Teeth3DS JSON")
    m.add_argument("-o", "--out", type=Path, required=True,
                   help="output folder: STEM_measurements.json per input, teeth.csv, bolton.csv (upper and lower "
                        "of one patient paired by patient id or file name)")
    m.add_argument("--report", action="store_true", help="also write OUT/STEM_report.html per input and OUT/index.html")
    m.set_defaults(func=_cmd_measure)

    # --- review ---------------------------------------------------------------
    r = sub.add_parser("review", help="review and correct segmented scans in the browser (a local web app)")
    r.add_argument("out", type=Path, metavar="OUT",
                   help="output folder of toothseg segment (summary.csv, STEM.ply, STEM.json)")
    r.add_argument("--port", type=int, default=8765, help="port on 127.0.0.1 (default 8765; 0: any free port)")
    r.add_argument("--no-browser", action="store_true", help="only print the address; do not open a browser")
    r.set_defaults(func=_cmd_review)

    for command in sub.choices.values():  # --debug also after the subcommand; SUPPRESS keeps one given before
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    return p


def _cmd_segment(args: argparse.Namespace) -> int:
    from collections import Counter

    from rich.console import Console

    from .batch import SUMMARY, Row, run_batch

    err = Console(stderr=True, markup=False, highlight=False, soft_wrap=True)

    def report(row: Row) -> None:
        if row.status == "error":
            hint = f"; {DEBUG_HINT}" if row.traceback and not args.debug else ""
            err.print(f"toothseg: error: {row.error}{hint}", style="red")
            if row.traceback and args.debug:
                err.print(row.traceback, end="")
        elif row.status == "ok":
            for repair in row.warnings:
                err.print(f"toothseg: note: {row.path}: {repair}")
            review = f", NEEDS REVIEW (numbering confidence {row.confidence:.2f})" if row.needs_review else ""
            print(f"{row.path}: {row.jaw} jaw, teeth {' '.join(map(str, row.teeth))}{review} "
                  f"({row.seconds:.1f} s) -> {', '.join(str(args.out / o) for o in row.outputs)}", flush=True)

    folders = any(p.is_dir() for p in args.inputs)
    rows = run_batch(args.inputs, args.out, workers=args.workers, executor=args.executor, scheduler=args.scheduler,
                     jaw=args.jaw, model=args.model, recursive=args.recursive,
                     summary=args.out / SUMMARY if folders else None, on_row=report,
                     render=args.render, viewer=args.viewer, tooth_meshes=args.tooth_meshes,
                     mesh_format=args.mesh_format, report=args.report)
    n = Counter(r.status for r in rows)
    if folders:
        print(f"{len(rows)} scans: {n['ok']} segmented, {n['skipped']} done before, {n['error']} failed; "
              f"{args.out / SUMMARY}")
    return 2 if n["error"] else 0


def _cmd_measure(args: argparse.Namespace) -> int:
    import json

    from .batch import write_measurement_tables
    from .io import read_scan, write_text_atomic
    from .measure import bolton_by_patient, measure
    from .orient import canonical_frame
    from .report import REPORT_SUFFIX, write_report

    scans = [read_scan(p) for p in args.inputs]
    for s in scans:
        if s.face_labels is None or not (s.face_labels > 0).any():
            raise InputError(f"{s.path}: no tooth labels (give a PLY with a face 'label' property, or an OBJ with "
                             "its Teeth3DS JSON beside it)")
        if s.jaw is None:
            raise InputError(f"{s.path}: its labels mix upper and lower teeth")
    names = [s.path.stem for s in scans]
    if len(set(names)) < len(names):
        raise InputError("two inputs have the same file name; their outputs would overwrite each other")
    docs, frames = [], []
    for s in scans:
        frames.append(canonical_frame(s.mesh))
        docs.append({"file": s.path.stem, "jaw": s.jaw, "id_patient": s.id_patient or s.path.stem.split("_")[0],
                     "measurements": measure(s.mesh, s.face_labels, s.jaw, frames[-1]).to_json(),
                     "report": f"{s.path.stem}{REPORT_SUFFIX}" if args.report else None})
    pairs = bolton_by_patient(docs)
    for s, d, frame in zip(scans, docs, frames):
        if d["id_patient"] in pairs:
            d["bolton"] = pairs[d["id_patient"]]
        out = args.out / f"{s.path.stem}_measurements.json"
        write_text_atomic(out, json.dumps({k: d[k] for k in ("id_patient", "jaw", "measurements", "bolton") if k in d},
                                          indent=1))
        written = [out]
        if args.report:
            title = f"{s.path.stem}: {s.jaw} jaw, {len(d['measurements']['teeth'])} teeth (labels given)"
            written.append(write_report(args.out / d["report"], title, frame.apply(s.mesh), s.face_labels, s.jaw,
                                        d["measurements"], bolton=d.get("bolton")))
        print(f"{s.path}: {s.jaw} jaw, {len(d['measurements']['teeth'])} teeth -> {', '.join(map(str, written))}")
    for f in write_measurement_tables(args.out, docs, index=args.report):
        print(f)
    return 0


def _cmd_features(args: argparse.Namespace) -> int:
    from .features.batch import compute_files, fit_files

    results = compute_files(args.inputs, args.out, workers=args.workers, orient=not args.no_orient)
    failed = [r for r in results if r.error is not None]
    done = [r for r in results if r.error is None]
    for r in failed:
        print(f"toothseg: error: {r.error}", file=sys.stderr)
    n_cached = sum(r.cached for r in done)
    print(f"{len(done)} meshes ({n_cached} already cached) in {args.out}; "
          f"{sum(r.seconds for r in done if not r.cached):.1f} s computing")
    if args.normalizer is not None and done:
        print(fit_files(done, args.out).save(args.normalizer))
    return 2 if failed else 0


def _orient_line(path: Path, jaw: str) -> str:
    """The output line of one scan, checked and oriented as segment does (notes on stderr)."""
    from .io import read_mesh
    from .orient import JawDetector, canonical_frame, resolve_jaw
    from .validate import check_scan

    mesh = read_mesh(path)
    try:
        checked = check_scan(mesh)
        frame = canonical_frame(checked.mesh)
        canon = frame.apply(checked.mesh)
        jaw_ = resolve_jaw(canon, jaw)
    except InputError as e:  # the checks' messages do not know the file
        raise InputError(f"{path}: {e}") from None
    for repair in checked.repairs:
        print(f"toothseg: note: {path}: {repair}", file=sys.stderr)
    how = "detected" if jaw == "auto" else "given"
    rows = ";".join(" ".join(f"{v:.6g}" for v in row) for row in frame.matrix[:3])
    return f"{path}\t{frame.mode}\t{jaw_} ({how}, P(upper)={JawDetector().proba_upper(canon):.3f})\t{rows}"


def _cmd_orient(args: argparse.Namespace) -> int:
    failed = 0
    for path in args.inputs:  # a bad scan is one error line; the others go on
        try:
            print(_orient_line(path, args.jaw))
        except InputError as e:
            print(f"toothseg: error: {e}", file=sys.stderr)
            failed += 1
    return 2 if failed else 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    paths, scores = run_demo(args.out)
    for path in paths:
        print(path)
    print(f"area accuracy {scores['accuracy']:.4f}, teeth/gingiva {scores['teeth_gingiva_accuracy']:.4f}, "
          f"FDI identification {scores['identification_rate']:.4f}, DCD {scores['dcd_mean']:.3f} mm")
    return 0


def _cmd_synth(args: argparse.Namespace) -> int:
    from .io import write_mesh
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
    for path in write_mesh(args.out, arch.mesh, arch.labels, jaw=arch.jaw):
        print(path)
    if args.png is not None:
        from .render import render_occlusal

        print(render_occlusal(arch.mesh, arch.labels, args.png, f"synthetic {args.jaw} arch, seed {args.seed}"))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .metrics import evaluate_files, report_tables, to_json

    result = evaluate_files(args.pred, args.gt, args.border_band)
    if args.json:
        print(to_json(result))
    else:
        from rich.console import Console

        console = Console()
        for table in report_tables(result):
            console.print(table)
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import shlex

    from .crowns import fit_crown_model
    from .nets.recipe import VARIANTS, train_variant
    from .numbering import ARCH_FILE, fit_arch_model

    if args.variant not in VARIANTS:
        raise InputError(f"unknown variant {args.variant!r}; expected one of: {', '.join(VARIANTS)}")
    for d in args.data:
        if not (d / "manifest.csv").is_file() and not (d / "summary.csv").is_file():
            raise InputError(f"{d}: no manifest.csv and no summary.csv (expected the shared data folder or a "
                             "folder reviewed with toothseg review)")
    opts = [a for d in args.data for a in ("--data", str(d))]
    opts += ["--out", str(args.out), "--variant", args.variant,
             "--faces-per-scan", str(args.faces_per_scan), "--seed", str(args.seed)]
    opts += ["--epochs", str(args.epochs)] if args.epochs is not None else []
    opts += ["--cache", str(args.cache)] if args.cache is not None else []
    opts += ["--sources", *args.sources] if args.sources is not None else []
    opts += ["--augment", *args.augment] if args.augment else []
    opts += ["--no-feature-augment"] if args.no_feature_augment else []
    opts += ["--drop-blocks", *args.drop_blocks] if args.drop_blocks else []
    opts += ["--crown-epochs", str(args.crown_epochs)] if args.crown_epochs != 30 else []
    opts += ["--only-crowns"] if args.only_crowns else []
    command = "toothseg train " + shlex.join(opts)
    if args.only_crowns:
        if not (args.out / "meta.json").is_file():
            raise InputError(f"{args.out}: no trained model (meta.json) to add the crown network to")
    else:
        train_variant(
            args.data, args.out, variant=args.variant, cache_dir=args.cache, epochs=args.epochs,
            faces_per_scan=args.faces_per_scan, resume=args.resume, seed=args.seed, command=command,
            sources=args.sources, augment=args.augment, feature_augment=not args.no_feature_augment,
            drop_blocks=args.drop_blocks,
        )
    fit_arch_model(args.data, sources=args.sources, atypical="atypical" in args.augment, seed=args.seed).save(
        args.out / ARCH_FILE)  # the numbering's statistics, same scans (and atypical variants)
    fit_crown_model(args.data, sources=args.sources, partial="partial" in args.augment, epochs=args.crown_epochs,
                    seed=args.seed).save(
        args.out, meta={"training_command": command})  # the crown network, same scans
    print(args.out)
    return 0


def _cmd_review(args: argparse.Namespace) -> int:
    from .review.app import make_server

    server = make_server(args.out, args.port)
    url = f"http://{server.host}:{server.port}/"
    print(f"reviewing {args.out} at {url} (Ctrl-C to stop)", flush=True)
    if not args.no_browser:
        import webbrowser

        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    args = None
    try:
        args = _parser().parse_args(argv)
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"toothseg: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("toothseg: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `toothseg evaluate --json | head`
        sys.stderr.close()
        return 141
    except Exception as e:
        if isinstance(e, OSError) and e.filename is not None:  # a file or folder that cannot be opened or made
            print(f"toothseg: error: {e.filename}: {e.strerror or e}", file=sys.stderr)
            return 2
        if args is not None and args.debug:
            raise
        print(f"toothseg: error: unexpected {type(e).__name__}: {' '.join(str(e).split())}; {DEBUG_HINT}",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
