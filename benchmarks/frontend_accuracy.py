"""Front-end accuracy on the shared scans: canonical frame, jaw detection, rough regions.

Run: ``nice .venv/bin/python benchmarks/frontend_accuracy.py [--poses 3] [--fit-jaw] [--splits val test]``
(reads ``../shared/data``; about 3 minutes on 2 cores for every scan; ``--splits`` keeps only the
manifest's scans of those splits, for the whole run or for ``--sweep``).

* Orientation: every scan is moved by ``--poses`` seeded random rigid motions (rotation uniform on
  SO(3), translation up to ±100 mm); the frame found must put the patient's left teeth at
  ``x · left_sign(jaw) > 0`` (2x at +x on upper jaws, 4x at +x on lower jaws: see
  :mod:`toothseg.orient` on handedness), the incisors (types 1–2) anterior of the molars (types 6–8)
  and the crowns above the gingiva. Labels are used only to check, never by the algorithm.
* Jaw: the bundled :class:`JawDetector` on every scan (the scan's own jaw is never read by it),
  also counted per split (it was fitted on the train split, so val and test are held out);
  with ``--fit-jaw`` also a fit on the manifest's train split only (its coefficients are the
  bundled defaults), scored on train (in-sample), val and test (held out), per source, and
  leave-one-patient-out refits over all scans. Features are taken in the canonical frame.
* Regions: area share of faces where the binary cut (teeth / gingiva) agrees with the labels,
  for the defaults and for the paper's λ = 100 with Eq. 3 unremapped.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rich.progress import track

from toothseg.data import find_shared_data, read_manifest
from toothseg.fdi import is_left, tooth_type
from toothseg.io import read_scan
from toothseg.orient import JawDetector, canonical_frame, jaw_features, left_sign
from toothseg.regions import RoughRegions


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = rng.uniform(-100, 100, 3)
    return m


def _checks(c: np.ndarray, labels: np.ndarray, jaw: str) -> dict[str, bool]:
    teeth = labels > 0
    t = tooth_type(labels)
    left, right = teeth & is_left(labels), teeth & ~is_left(labels)
    return {
        "left": bool(np.sign(c[left, 0].mean() - c[right, 0].mean()) == left_sign(jaw)),
        "anterior": bool(c[teeth & (t <= 2), 1].mean() > c[t >= 6, 1].mean()),
        "occlusal": bool(c[teeth, 2].mean() > c[~teeth, 2].mean()),
    }


def _label_axes(c: np.ndarray, labels: np.ndarray, jaw: str) -> tuple[np.ndarray, np.ndarray]:
    """Occlusal and anterior axes from the labels alone: normal of the plane of the tooth
    centroids (toward the crowns), and the mean left–right direction of same-type tooth pairs
    turned by the jaw's handedness (z × x)."""
    teeth = labels > 0
    ids = np.unique(labels[teeth])
    cents = np.array([c[labels == i].mean(axis=0) for i in ids])
    z = np.linalg.svd(cents - cents.mean(axis=0))[2][2]
    z = z if (c[teeth].mean(axis=0) - c[~teeth].mean(axis=0)) @ z > 0 else -z
    pairs = []
    for i in ids[is_left(ids)]:
        mate = i - 10 if jaw == "upper" else i + 10  # the same tooth on the right
        if mate in ids:
            d = cents[ids == i][0] - cents[ids == mate][0]
            d -= (d @ z) * z
            pairs.append(d / np.linalg.norm(d))
    x = np.mean(pairs, axis=0) * left_sign(jaw)
    x -= (x @ z) * z
    return z, np.cross(z, x / np.linalg.norm(x))


def _sweep(root, entries) -> None:
    """Agreement of the regions cut over a grid of Eq. 3 thresholds and λ (at 16k faces)."""
    thresholds, lams = (0.5, 0.65, 0.7, 0.75, 0.8), (0.0, 3.0, 5.0, 10.0, 28.0, 100.0)
    acc = np.zeros((len(entries), len(thresholds), len(lams)))
    for i, e in enumerate(track(entries, description="regions sweep")):
        scan = read_scan(root / e.file)
        mc = canonical_frame(scan.mesh).apply(scan.mesh)
        gt, area = scan.face_labels > 0, mc.face_areas
        sharp = RoughRegions().fit_predict(mc).sharp
        for j, t in enumerate(thresholds):
            for k, lam in enumerate(lams):
                rr = RoughRegions(threshold=t, lam=lam)
                acc[i, j, k] = area[rr.cut(mc, rr.gingiva_cost(mc, sharp)) == gt].sum() / mc.area
    print("| threshold \\ λ at 16k faces | " + " | ".join(f"{lam:g}" for lam in lams) + " |")
    print("|---" * (len(lams) + 1) + "|")
    for j, t in enumerate(thresholds):
        cells = [f"{acc[:, j, k].mean():.3f} / {np.percentile(acc[:, j, k], 5):.3f} / {acc[:, j, k].min():.3f}" for k in range(len(lams))]
        print(f"| {t:g} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=3, help="random rigid motions per scan")
    ap.add_argument("--fit-jaw", action="store_true",
                    help="fit the jaw detector on the train split (val/test held out); leave-one-patient-out refits")
    ap.add_argument("--sweep", action="store_true",
                    help="only the regions grid: threshold x lambda, mean / 5th percentile / min agreement")
    ap.add_argument("--splits", nargs="+", metavar="SPLIT",
                    help="only the manifest's scans of these splits (e.g. val test: the held-out ones)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    root = find_shared_data()
    if root is None:
        raise SystemExit("../shared/data not present")
    entries = read_manifest(root)
    if args.splits:
        entries = [e for e in entries if e.split in args.splits]
        if not entries:
            raise SystemExit(f"no scans in the splits {args.splits}")
    if args.fit_jaw and not any(e.split == "train" for e in entries):
        raise SystemExit("--fit-jaw needs the train split")
    print(f"splits: {' '.join(sorted({e.split for e in entries}))} ({len(entries)} scans)")
    if args.sweep:
        return _sweep(root, entries)
    rng = np.random.default_rng(args.seed)
    detector = JawDetector()
    default_rr, paper_rr = RoughRegions(), RoughRegions(lam=100.0, threshold=0.5)
    failures, n_trials, feats, jaws, patients = [], 0, [], [], []
    detected, agree_default, agree_paper = [], [], []
    t_orient = t_jaw = t_regions = 0.0
    z_err, y_err = [], []
    for e in track(entries, description="shared scans"):
        scan = read_scan(root / e.file)
        for _ in range(args.poses):
            moved = scan.mesh.transformed(_random_pose(rng))
            t0 = time.perf_counter()
            frame = canonical_frame(moved)
            t_orient += time.perf_counter() - t0
            cc = frame.apply(moved).face_centroids
            ok = _checks(cc, scan.face_labels, e.jaw)
            zl, yl = _label_axes(cc, scan.face_labels, e.jaw)
            z_err.append(np.degrees(np.arccos(np.clip(zl[2], -1, 1))))
            y_err.append(np.degrees(np.arccos(np.clip(yl[1] / np.linalg.norm(yl[:2]), -1, 1))))
            n_trials += 1
            if not all(ok.values()):
                failures.append((e.file, [k for k, v in ok.items() if not v]))
        mc = canonical_frame(moved).apply(moved)
        t0 = time.perf_counter()
        f = jaw_features(mc)
        detected.append("upper" if detector.decision(f) > 0 else "lower")
        t_jaw += time.perf_counter() - t0
        feats.append(f)
        jaws.append(e.jaw)
        patients.append(e.patient)
        area, gt = mc.face_areas, scan.face_labels > 0
        t0 = time.perf_counter()
        r = default_rr.fit_predict(mc)
        t_regions += time.perf_counter() - t0
        agree_default.append(area[r.teeth == gt].sum() / mc.area)
        paper_rr.reference_faces = mc.n_faces  # λ = 100 per face at the scan's own resolution, as written
        p = paper_rr.gingiva_cost(mc, r.sharp)
        agree_paper.append(area[paper_rr.cut(mc, p) == gt].sum() / mc.area)
    n = len(entries)
    jaws_a, det_a = np.array(jaws), np.array(detected)
    print(f"scans: {n}, poses per scan: {args.poses}")
    print(f"orientation: {n_trials - len(failures)}/{n_trials} trials pass all checks "
          f"({100 * (n_trials - len(failures)) / n_trials:.2f} %); failures: {failures or 'none'}")
    for name, err in (("z (occlusal)", z_err), ("y (anterior, in the occlusal plane)", y_err)):
        err = np.array(err)
        print(f"  {name} vs label-derived axis: median {np.median(err):.1f}°, 95th pct {np.percentile(err, 95):.1f}°, max {err.max():.1f}°")
    print(f"  mean time per frame {1000 * t_orient / n_trials:.0f} ms")
    wrong = [e.file for e, d in zip(entries, detected) if d != e.jaw]
    print(f"jaw (bundled detector): {(det_a == jaws_a).sum()}/{n} correct "
          f"({100 * (det_a == jaws_a).mean():.2f} %); wrong: {wrong or 'none'}; {1000 * t_jaw / n:.0f} ms per scan")
    for jaw in ("upper", "lower"):
        k = jaws_a == jaw
        print(f"  {jaw}: {(det_a[k] == jaw).sum()}/{k.sum()}")
    split_a, source_a = np.array([e.split for e in entries]), np.array([e.source for e in entries])
    for split in sorted(set(split_a)):
        k = split_a == split
        per_source = ", ".join(f"{s} {(det_a[k & (source_a == s)] == jaws_a[k & (source_a == s)]).sum()}/"
                               f"{(k & (source_a == s)).sum()}" for s in np.unique(source_a[k]))
        print(f"  {split}: {(det_a[k] == jaws_a[k]).sum()}/{k.sum()} [{per_source}]")
    if args.fit_jaw:
        fa, pa = np.array(feats), np.array(patients)
        splits, sources = np.array([e.split for e in entries]), np.array([e.source for e in entries])
        train = splits == "train"
        d = JawDetector().fit(fa[train], jaws_a[train])
        np.set_printoptions(precision=4, suppress=True)
        print(f"jaw, fit on the train split ({train.sum()} scans): mean={d.mean}, scale={d.scale}, "
              f"weights={d.weights}, bias={d.bias:.4f}")
        logit = d.decision(fa)
        pred = np.where(logit > 0, "upper", "lower")
        for split, kind in (("train", "in-sample"), ("val", "held out"), ("test", "held out")):
            k = splits == split
            per_source = ", ".join(
                f"{s} {(pred[k & (sources == s)] == jaws_a[k & (sources == s)]).sum()}/{(k & (sources == s)).sum()}"
                for s in np.unique(sources[k])
            )
            wrong_k = [entries[i].file for i in np.flatnonzero(k & (pred != jaws_a))]
            closest = np.flatnonzero(k)[np.argmin(np.abs(logit[k]))]
            print(f"  {split} ({kind}): {(pred[k] == jaws_a[k]).sum()}/{k.sum()} "
                  f"({100 * (pred[k] == jaws_a[k]).mean():.2f} %) [{per_source}]; wrong: {wrong_k or 'none'}; "
                  f"smallest |logit| {abs(logit[closest]):.2f} ({entries[closest].file})")
        out = np.empty(n, dtype=object)
        for p in np.unique(pa):
            tr = pa != p
            d = JawDetector().fit(fa[tr], jaws_a[tr])
            out[~tr] = np.where(d.decision(fa[~tr]) > 0, "upper", "lower")
        lopo_wrong = [entries[i].file for i in np.flatnonzero(out != jaws_a)]
        print(f"jaw, leave-one-patient-out refits: {(out == jaws_a).sum()}/{n} "
              f"({100 * (out == jaws_a).mean():.2f} %); wrong: {lopo_wrong or 'none'}")
    print(f"regions over the splits {' '.join(sorted(set(split_a)))}:")
    for name, ag in (("defaults (lam=3 @16k, threshold 0.75)", agree_default), ("paper (lam=100, threshold 0.5)", agree_paper)):
        a = np.array(ag)
        print(f"regions {name}: teeth/gingiva area agreement mean {a.mean():.3f}, median {np.median(a):.3f}, "
              f"5th pct {np.percentile(a, 5):.3f}, min {a.min():.3f} ({entries[int(a.argmin())].file})")
    print(f"  mean time per scan (defaults) {1000 * t_regions / n:.0f} ms")


if __name__ == "__main__":
    main()
