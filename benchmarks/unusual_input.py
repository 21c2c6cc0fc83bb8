"""Unusual input: the record of ``toothseg.validate``'s winding repair and two-jaw detector
(``outward_score``, ``check_scan``, ``holds_two_jaws``, the shipped functions) on every shared scan,
crops of them, synthetic arches and bites.

* every shared scan (``manifest.csv`` order): outward score > 0, and < 0 once its faces are reversed;
  ``check_scan`` notes a reversal on the reversed scan only; with five 3 mm discs of faces flipped, or
  1 % of the faces flipped one by one (both also on the reversed scan), ``check_scan`` restores the
  scan's own faces exactly; the scan, and the scan cut in two halves (left/right, front/back) set 1 mm
  apart, are not taken for two jaws;
* crops of the scans (the kinds of ``benchmarks/partial.py``, each side, margins 0 and 3 mm, at least
  2 teeth and 1000 faces): outward score > 0 (and < 0 reversed), not two jaws;
* bites: the two jaws of every patient with both in one mesh (the lower turned over above the
  upper, crown tips -1, 0.5, 3 and 8 mm apart), randomly posed, also reversed: refused as two jaws;
* synthetic arches (each jaw, with and without a cast base, 4 seeds of noise / crowding / bubbles /
  missing teeth, 8k, 16k and 60k faces), randomly posed: outward > 0 and < 0 reversed, not two
  jaws, the reversed arch flipped back exactly; synthetic bites (with and without bases) refused.

Each line reads ``check: passed/total``, with up to five of the failing cases. Poses and flipped
faces come from one generator seeded by ``--seed``.

    nice .venv/bin/python benchmarks/unusual_input.py [--data DIR] [--limit N] [--seed 0]

``--limit N`` takes the first N scans of the manifest (a quick check; bites need both jaws of a
patient among them); the synthetic part is always run in full.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import track
from scipy.spatial.transform import Rotation

from toothseg.data import find_shared_data
from toothseg.io import read_scan
from toothseg.mesh import Mesh
from toothseg.orient import canonical_frame
from toothseg.synth import make_arch
from toothseg.synth.partial import PARTIAL_KINDS, crop_teeth, partial_teeth
from toothseg.validate import check_scan, holds_two_jaws, outward_score

TURN = np.diag([-1.0, 1.0, -1.0, 1.0])
"""Half a turn about the y axis: the lower jaw upside down, its occlusal side facing the upper's."""

_progress = Console(stderr=True)


def bite(up: Mesh, lo: Mesh, gap: float = 0.5) -> Mesh:
    """Upper and lower in one file: both in the upper's canonical frame, the lower turned over
    above it (occlusal sides facing), its crown tips `gap` mm from the upper's."""
    u = canonical_frame(up).apply(up)
    lw = canonical_frame(lo).apply(lo).transformed(TURN)
    dz = np.quantile(u.vertices[:, 2], 0.99) - np.quantile(lw.vertices[:, 2], 0.01) + gap
    lw = lw.transformed(np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, dz], [0, 0, 0, 1.0]]))
    return Mesh(np.concatenate([u.vertices, lw.vertices]), np.concatenate([u.faces, lw.faces + u.n_vertices]))


def rev(m: Mesh) -> Mesh:
    """The same mesh with every face's winding reversed."""
    return Mesh(m.vertices, m.faces[:, ::-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None, help="shared data folder (default: find_shared_data())")
    ap.add_argument("--limit", type=int, default=None, help="only the first N scans of the manifest")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    data = args.data or find_shared_data()
    if data is None or not (Path(data) / "manifest.csv").is_file():
        ap.error("no shared data folder (give --data DIR, or set TOOTHSEG_DATA)")
    data = Path(data)
    rng = np.random.default_rng(args.seed)

    def pose(m: Mesh) -> Mesh:
        t = np.eye(4)
        t[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        t[:3, 3] = rng.uniform(-50, 50, 3)
        return m.transformed(t)

    tally: dict[str, tuple[int, int, list[str]]] = {}

    def count(name: str, ok, what: str = "") -> None:
        n, k, bad = tally.get(name, (0, 0, []))
        tally[name] = (n + 1, k + bool(ok), bad + ([what] if not ok else []))

    with open(data / "manifest.csv", newline="") as fh:
        recs = list(csv.DictReader(fh))[:args.limit]
    scans = {r["file"]: read_scan(data / r["file"])
             for r in track(recs, description=f"reading {len(recs)} scans", console=_progress, transient=True)}
    margin = {"scan": [], "crop": []}
    for f, s in track(scans.items(), description="scans and crops", console=_progress, transient=True):
        m = s.mesh
        sc = outward_score(m)
        margin["scan"].append(sc)
        count("shared scan outward > 0", sc > 0, f)
        count("shared scan reversed < 0", outward_score(rev(m)) < 0, f)
        c = check_scan(m)
        count("shared scan: no reversal note", not any("reversed" in r for r in c.repairs), f)
        c = check_scan(rev(m))
        count("reversed shared scan: reversal note", any("reversed" in r for r in c.repairs), f)
        count("shared scan not two jaws", not holds_two_jaws(m), f)
        ref = check_scan(m).mesh.faces
        flip = np.zeros(m.n_faces, bool)
        for i in rng.choice(m.n_faces, 5, replace=False):  # five discs of 3 mm flipped
            flip |= np.linalg.norm(m.face_centroids - m.face_centroids[i], axis=1) < 3.0
        scattered = rng.random(m.n_faces) < 0.01  # and 1 % of the faces one by one
        for what, fl in (("discs", flip), ("scattered", scattered)):
            bad = Mesh(m.vertices, np.where(fl[:, None], m.faces[:, ::-1], m.faces))
            count(f"shared scan with {what} flipped: restored", np.array_equal(check_scan(bad).mesh.faces, ref), f)
            count(f"reversed shared scan with {what} flipped: restored",
                  np.array_equal(check_scan(rev(bad)).mesh.faces, ref), f)
        can = canonical_frame(m).apply(m)
        for axis in (0, 1):  # left/right halves and front/back halves, 1 mm apart: two pieces side by side
            side = can.face_centroids[:, axis] > np.median(can.face_centroids[:, axis])
            a, _ = can.submesh(side)
            b, _ = can.submesh(~side)
            v = np.concatenate([a.vertices, b.vertices + np.eye(3)[axis]])
            halves = Mesh(v, np.concatenate([a.faces, b.faces + a.n_vertices]))
            count("shared scan cut in two halves not two jaws", not holds_two_jaws(halves), f"{f} axis {axis}")
        lab = s.face_labels
        teeth = np.unique(lab[lab > 0])
        for kind in PARTIAL_KINDS[:4]:
            for side in (False, True):
                keep = partial_teeth(kind, teeth, side)
                if len(keep) < 2 or (kind == "anterior" and side):
                    continue
                for mg in (0.0, 3.0):
                    cm, _ = crop_teeth(m, lab, keep, mg)
                    if cm.n_faces < 1000:
                        continue
                    sc = outward_score(cm)
                    margin["crop"].append(sc)
                    what = f"{f} {kind} {side} {mg}"
                    count("crop outward > 0 (and reversed < 0)", sc > 0 and outward_score(rev(cm)) < 0, what)
                    count("crop not two jaws", not holds_two_jaws(cm), what)
    lowest_crop = min(margin["crop"]) if margin["crop"] else float("nan")
    print("shared scan outward score: min %.3f median %.3f; crops min %.3f"
          % (min(margin["scan"]), np.median(margin["scan"]), lowest_crop))

    # bites: the two jaws of every patient with both, several gaps, random pose, also reversed
    pat: dict[tuple[str, str], dict[str, str]] = {}
    for r in recs:
        pat.setdefault((r["source"], Path(r["file"]).stem.rsplit("_", 1)[0]), {})[r["jaw"]] = r["file"]
    pairs = [(k, j) for k, j in pat.items() if len(j) >= 2]
    for (src, pid), j in track(pairs, description=f"{len(pairs)} bites", console=_progress, transient=True):
        for gap in (-1.0, 0.5, 3.0, 8.0):
            b = pose(bite(scans[j["upper"]].mesh, scans[j["lower"]].mesh, gap))
            count("bite refused", holds_two_jaws(b), f"{src} {pid} gap {gap}")
            count("reversed bite refused", holds_two_jaws(rev(b)), f"{src} {pid} gap {gap}")

    # synthetic arches, then synthetic bites
    arches = [(jaw, base, seed) for jaw in ("upper", "lower") for base in (False, True) for seed in range(4)]
    for jaw, base, seed in track(arches, description="synthetic arches", console=_progress, transient=True):
        kw = dict(noise=0.02 * seed, crowding=0.25 * seed, bubbles=seed, base=base,
                  missing=((16, 25) if jaw == "upper" else (36, 45)) if seed == 2 else ())
        for nf in (8000, 16000, 60000):
            m = pose(make_arch(jaw, n_faces=nf, seed=seed, **kw).mesh)
            what = f"{jaw} {base} {seed} {nf}"
            count("synthetic outward > 0, reversed < 0", outward_score(m) > 0 and outward_score(rev(m)) < 0, what)
            count("synthetic not two jaws", not holds_two_jaws(m), what)
            c = check_scan(rev(m))
            count("synthetic reversed: flipped back exactly", np.array_equal(c.mesh.faces, m.faces), what)
    casts = [(seed, base) for seed in range(4) for base in (False, True)]
    for seed, base in track(casts, description="synthetic bites", console=_progress, transient=True):
        u = make_arch("upper", n_faces=16000, seed=seed, base=base).mesh
        lo = make_arch("lower", n_faces=16000, seed=seed, base=base).mesh
        for gap in (-1.0, 0.5, 3.0):
            b = pose(bite(u, lo, gap))
            count("synthetic bite refused" + (" (casts)" if base else ""), holds_two_jaws(b), f"{seed} {gap}")

    for name, (n, k, bad) in tally.items():
        print(f"{name}: {k}/{n}" + (f"  wrong: {bad[:5]}" if bad else ""))


if __name__ == "__main__":
    main()
