"""toothseg beside MeshSegNet and DGCNN on the same scans, CPU and metrics.

Methods: ``toothseg`` (the bundled default), ``toothseg two-level`` (the bundled Table 1 CNNs) and
the peers of this folder, each trained by ``train.py`` into ``PEERS/NAME/all`` (every source),
``PEERS/NAME/without-SRC`` (source transfer) and ``PEERS/NAME-rotate/all`` (the papers' random
rotations). Every method gets the scan as a user gives it and returns labels on every input face.

Tables (Markdown, printed and written to ``OUT/compare.md``):

1. shared test, per source and pooled: area accuracy (Eq. 12), teeth/gingiva, mean tooth IoU,
   FDI identification (pooled over teeth), median DCD, the 3DTeethSeg'22 TSA / TLA score / TIR as
   its script computes them and the corrected TSA (instance F1) / TIR (all GT teeth), jaw right;
2. shared test with every scan turned by its own random rotation and moved by up to 30 mm (what a
   user may feed: the files' own frames are consistent within a source); the peers trained with
   random rotations see these coordinates, the others (and toothseg) find their canonical frame;
3. source transfer: each source's val + test scored by the model trained without it
   (toothseg's from ``benchmarks/transfer.py`` in ``--toothseg-transfer`` and, for two-level, its
   ``--variant two-level`` run in ``--two-level-transfer``; the peers' in
   ``PEERS/NAME/without-SRC``); a model not trained is a missing row, said under the table;
4. seconds per 16k-face scan (shared ios3d/001_upper) and per 250k-face scan (synthetic arch),
   median of 3 runs after a warm-up, and the peak RSS while segmenting it (models loaded, the
   warm-up's peak forgotten: ``/proc/self/clear_refs``), each method and case in its own subprocess.

Per-scan rows are kept in ``OUT/rows.json`` keyed by method, model (its ``meta.json``'s hash) and
scan, so a rerun scores only what is new; ``--only METHOD ...`` scores (and tables) only those methods,
``--tables test turned transfer`` (default all) only those tables.

Run: ``nice .venv/bin/python benchmarks/peers/compare.py --out /work/runs/peers/compare
--peers /work/runs/peers --toothseg-transfer /work/runs/transfer``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
from rich.progress import track
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).parent))

from toothseg.data import Item, SharedDataset, find_shared_data, read_manifest  # noqa: E402
from toothseg.io.atomic import write_text_atomic  # noqa: E402
from toothseg.mesh import Mesh  # noqa: E402
from toothseg.metrics import TOOTH_ERRORS, evaluate  # noqa: E402

PEERS = {"MeshSegNet": "meshsegnet", "DGCNN": "dgcnn"}
KEYS = ("accuracy", "teeth_gingiva_accuracy", "mean_iou", "n_gt_teeth", *(f"errors_{k}" for k in TOOTH_ERRORS),
        "dcd_mean", "tsa", "tla_score", "tir", "tsa_instance_f1", "tir_all_gt")
COLUMNS: dict[str, Callable[[list[dict]], float]] = {  # name → one group of per-scan rows as one number
    "area acc.": lambda rs: float(np.mean([r["accuracy"] for r in rs])),
    "teeth/gingiva": lambda rs: float(np.mean([r["teeth_gingiva_accuracy"] for r in rs])),
    "mean IoU": lambda rs: float(np.mean([r["mean_iou"] for r in rs])),
    "FDI id.": lambda rs: 1 - sum(r[f"errors_{k}"] for r in rs for k in TOOTH_ERRORS) / max(1, sum(r["n_gt_teeth"] for r in rs)),
    "DCD mm": lambda rs: float(np.median([r["dcd_mean"] for r in rs])),  # median: a missed cut is inf
    "TSA": lambda rs: float(np.mean([r["tsa"] for r in rs])),
    "TLA score": lambda rs: float(np.nanmean([r["tla_score"] for r in rs])),
    "TIR": lambda rs: float(np.nanmean([r["tir"] for r in rs])),
    "TSA inst. F1": lambda rs: float(np.nanmean([r["tsa_instance_f1"] for r in rs])),
    "TIR all GT": lambda rs: float(np.nanmean([r["tir_all_gt"] for r in rs])),
    "jaw right": lambda rs: float(np.mean([r["jaw_ok"] for r in rs])),
}

Segment = Callable[[Mesh], tuple[np.ndarray, str]]


def trained(directory: Path) -> bool:
    """A peer's training finished in ``directory`` (its ``meta.json`` says every epoch is done)."""
    meta = directory / "meta.json"
    return meta.is_file() and (m := json.loads(meta.read_text())).get("epochs_done") == m.get("epochs")


def load_method(kind: str, model: str | None) -> Segment:
    """``mesh -> (labels on its faces, jaw)`` for ``kind`` ("toothseg" or a peer's module name)."""
    if kind == "toothseg":
        from toothseg.pipeline import Segmenter

        segmenter = Segmenter(model=model)

        def run(mesh: Mesh) -> tuple[np.ndarray, str]:
            seg = segmenter.segment(mesh)
            return seg.labels, seg.jaw

        return run
    from train import load

    return load(model).segment


def model_id(kind: str, model: str | None) -> str:
    """Identifies a trained model: its ``meta.json``'s hash (the bundled default: "bundled")."""
    if model is None:
        return f"{kind}:bundled"
    from toothseg.nets.predict import BUNDLED, default_model_dir

    d = default_model_dir(model) if kind == "toothseg" and model in BUNDLED else Path(model)
    return f"{kind}:" + hashlib.sha1((d / "meta.json").read_bytes()).hexdigest()[:16]


def turned(items: list[Item], seed: int = 0) -> list[Item]:
    """Each scan rotated by a uniformly random rotation and moved by up to 30 mm per axis (seeded
    per scan by ``seed`` and its place in ``items``), its name marked ``@turned``."""
    out = []
    for i, it in enumerate(items):
        m = np.eye(4)
        m[:3, :3] = Rotation.random(random_state=seed + i).as_matrix()
        m[:3, 3] = np.random.default_rng(seed + i).uniform(-30, 30, 3)
        out.append(replace(it, name=f"{it.name}@turned", mesh=it.mesh.transformed(m)))
    return out


def score(kind: str, model: str | None, items: list[Item], rows: dict[str, dict], label: str) -> list[dict]:
    """One row per scan (cached in ``rows`` by model and file)."""
    mid = model_id(kind, model)
    todo = [it for it in items if f"{mid}|{it.name}" not in rows]
    run = load_method(kind, model) if todo else None
    for it in track(todo, description=f"{label}: {len(todo)} scans"):
        t0 = time.perf_counter()
        labels, jaw = run(it.mesh)
        seconds = time.perf_counter() - t0
        ev = evaluate(it.mesh, labels, it.labels)
        rows[f"{mid}|{it.name}"] = {"file": it.name, "source": it.source, "split": it.split, "jaw_ok": jaw == it.jaw,
                                    "seconds": seconds} | {k: ev[k] for k in KEYS}
    return [rows[f"{mid}|{it.name}"] for it in items]


def table(results: dict[str, dict[str, list[dict]]], missing: list[str]) -> str:
    """Rows ``method, source`` (sources, then pooled), a column per metric of :data:`COLUMNS`."""
    head = ["method", "source", "scans", *COLUMNS]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method, by_source in results.items():
        groups = dict(by_source) | ({"all": [r for rs in by_source.values() for r in rs]} if len(by_source) > 1 else {})
        for src, rs in groups.items():
            vals = [f"{f(rs):.3f}" if name == "DCD mm" else f"{f(rs):.4f}" for name, f in COLUMNS.items()]
            out.append(f"| {method} | {src} | {len(rs)} | " + " | ".join(vals) + " |")
    if missing:
        out.append("\nNot measured (no model): " + "; ".join(missing))
    return "\n".join(out)


def speed_case(case: str, root: Path | None) -> Mesh:
    """The 16k-face shared scan or the 250k-face synthetic arch of ``benchmarks/segment.py``."""
    if case == "16k":
        return SharedDataset(root, source="ios3d")[1].mesh
    from toothseg.synth import make_arch

    return make_arch("upper", n_faces=250_000, seed=0).mesh


def time_one(kind: str, model: str | None, case: str, repeats: int) -> dict:
    """In this process: warm up on a small arch, segment ``case`` ``repeats`` times; seconds and peak RSS."""
    from toothseg.synth import make_arch

    run = load_method(kind, model)
    mesh = speed_case(case, find_shared_data())
    run(make_arch("upper", n_faces=4000, seed=1).mesh)  # model load, numba kernels
    Path("/proc/self/clear_refs").write_text("5")  # Linux: the peak RSS (VmHWM) restarts from the current RSS
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(mesh)
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "runs_s": times, "faces": mesh.n_faces,
            "peak_rss_mb": peak_rss_mb()}


def peak_rss_mb() -> float:
    """This process's peak resident set size (``VmHWM``) since start or the last reset, MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


def speed_table(methods: dict[str, tuple[str, str | None]], repeats: int) -> str:
    """Each method and case timed in a subprocess of this script (``--time``)."""
    out = ["| method | s per 16k-face scan | s per 250k-face scan | peak RSS 16k (MB) | peak RSS 250k (MB) |",
           "|---|---|---|---|---|"]
    for name, (kind, model) in methods.items():
        res = {}
        for case in ("16k", "250k"):
            cmd = [sys.executable, __file__, "--time", kind, str(model), case, "--repeats", str(repeats)]
            res[case] = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
        out.append(f"| {name} | {res['16k']['median_s']:.2f} | {res['250k']['median_s']:.1f} | "
                   f"{res['16k']['peak_rss_mb']:.0f} | {res['250k']['peak_rss_mb']:.0f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="folder for rows.json and compare.md")
    ap.add_argument("--peers", type=Path, default=None, help="folder of the peers' trained models (NAME/all, ...)")
    ap.add_argument("--toothseg-transfer", type=Path, default=None,
                    help="benchmarks/transfer.py's output folder (toothseg's without-SRC models)")
    ap.add_argument("--two-level-transfer", type=Path, default=None,
                    help="benchmarks/transfer.py --variant two-level's output folder")
    ap.add_argument("--data", type=Path, default=None, help="shared data folder (default: ../shared/data)")
    ap.add_argument("--only", nargs="+", default=None, metavar="METHOD",
                    help='score only these methods (e.g. "toothseg two-level"); the tables then hold only their rows')
    ap.add_argument("--tables", nargs="*", default=["test", "turned", "transfer"], choices=["test", "turned", "transfer"],
                    help="which accuracy tables to score (default: all three; none: the speed table alone)")
    ap.add_argument("--no-speed", action="store_true", help="skip the timing table")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per method and case")
    ap.add_argument("--time", nargs=3, metavar=("KIND", "MODEL", "CASE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.time:
        kind, model, case = args.time
        print(json.dumps(time_one(kind, None if model == "None" else model, case, args.repeats)))
        return
    root = args.data or find_shared_data()
    if root is None or args.out is None:
        raise SystemExit("needs --out and the shared data (../shared/data or --data)")
    args.out.mkdir(parents=True, exist_ok=True)
    cache = args.out / "rows.json"
    rows: dict[str, dict] = json.loads(cache.read_text()) if cache.is_file() else {}

    methods: dict[str, tuple[str, str | None]] = {"toothseg": ("toothseg", None), "toothseg two-level": ("toothseg", "two-level")}
    transfer: dict[str, dict[str, tuple[str, Path]]] = {"toothseg": {}, "toothseg two-level": {}}
    ours = {"toothseg": args.toothseg_transfer, "toothseg two-level": args.two_level_transfer}
    for name, module in PEERS.items():
        for suffix, label in (("", name), ("-rotate", f"{name} (random rotations)")):
            if args.peers and trained(args.peers / f"{module}{suffix}" / "all"):
                methods[label] = (module, str(args.peers / f"{module}{suffix}" / "all"))
        transfer[name] = {}
    sources = sorted({e.source for e in read_manifest(root)})
    for src in sources:
        for name, folder in ours.items():
            if folder and (folder / f"without-{src}" / "meta.json").is_file():
                transfer[name][src] = ("toothseg", folder / f"without-{src}")
        for name, module in PEERS.items():
            if args.peers and trained(args.peers / module / f"without-{src}"):
                transfer[name][src] = (module, args.peers / module / f"without-{src}")
    if args.only:
        if unknown := set(args.only) - set(methods) - set(transfer):
            raise SystemExit(f"--only: no such method (or not trained): {', '.join(sorted(unknown))}")
        methods = {k: v for k, v in methods.items() if k in args.only}
        transfer = {k: v for k, v in transfer.items() if k in args.only}
    if "transfer" not in args.tables:
        transfer = {}
    test = list(SharedDataset(root, split="test"))
    shared: dict[str, dict[str, dict[str, list[dict]]]] = {"test": {}, "turned": {}}  # table → method → source → rows
    for case in [c for c in shared if c in args.tables]:
        items = test if case == "test" else turned(test)
        for name, (kind, model) in methods.items():
            if case == "turned" and name == "toothseg two-level":  # the same front end as toothseg's default
                continue
            rs = score(kind, model, items, rows, f"{name}, shared {case}")
            write_text_atomic(cache, json.dumps(rows, indent=1, default=float))
            shared[case][name] = {src: [r for r in rs if r["source"] == src] for src in sources}
    held: dict[str, dict[str, list[dict]]] = {}
    missing = []
    for name, by_src in transfer.items():
        for src in sources:
            if src not in by_src:
                missing.append(f"{name} without {src}")
                continue
            items = list(SharedDataset(root, split=["val", "test"], source=src))
            kind, model = by_src[src]
            held.setdefault(name, {})[src] = score(kind, str(model), items, rows, f"{name} without {src}")
            write_text_atomic(cache, json.dumps(rows, indent=1, default=float))

    sections = {"test": ("Shared test (every method trained on the train split of all sources)", shared["test"], []),
                "turned": ("Shared test, every scan turned and moved at random (`turned`)", shared["turned"], []),
                "transfer": ("Source transfer (each source's val + test, model trained without that source)", held, missing)}
    parts = [f"## {head}\n\n{table(res, miss)}\n" for key, (head, res, miss) in sections.items() if key in args.tables]
    if not args.no_speed:
        parts.append(f"## Speed and memory (this CPU, 2 threads)\n\n{speed_table(methods, args.repeats)}\n")
    text = "\n".join(parts) + "\n"
    write_text_atomic(args.out / "compare.md", text)
    print(text)


if __name__ == "__main__":
    main()
