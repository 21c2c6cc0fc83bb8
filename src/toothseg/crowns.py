"""Whole-crown tooth identity: one network that reads a tooth instance as a
whole — its surface as points with normals in a tooth-local frame, no absolute position — and
gives its FDI class (jaw, side, type) or "not a crown".

This is the per-tooth second stage of the 3DTeethSeg'22 leaders (TGNet, Ben-Hamadou et al.
2023): the per-face type network reads where a face lies (the paper's COORD block) and types a
tooth by its place; the crown network types it by its shape (cusps, ridges, outline), the cue that
is independent of the chain model's place terms (:mod:`toothseg.numbering` combines them).

* **Tooth-local frame** (:func:`local_frames`): origin at the instance's area-weighted centroid,
  ``z`` the canonical occlusal axis, ``x`` the arch's tangent at the tooth in the chain's
  direction (from the previous to the next tooth, :func:`chain_tangents`), ``y = z × x`` (buccal
  or labial, away from the arch's inside). Mirroring a crown negates its ``x`` and swaps its side.
* **Classes** (:data:`CROWN_FDI`): 0 = not a crown, then the 32 permanent FDI numbers.
* **Training** (:meth:`CrownClassifier.fit`): ground-truth crowns of the train split, each also
  mirrored, with the augmentations that make a ground-truth crown look like a predicted one
  (:class:`CrownAugment`: border eroded or dilated, a sliver of the neighbour, points dropped,
  rotation about the occlusal axis, scale); gingiva patches near the teeth as "not a crown".
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .errors import reading
from .fdi import Jaw, all_labels, mirror
from .io.atomic import write_text_atomic
from .mesh import Mesh
from .teeth import (DEFAULT_BREADTH, MIN_PART, TAU1, arch_order, breadth_axis, chain_tangents, cut_in_two,
                    tooth_instances)

__all__ = [
    "CROWN_FDI", "CROWN_FILE", "N_CLASSES", "crown_class", "chain_tangents", "local_frames", "crown_cloud",
    "crown_candidates", "recover_crowns", "cut_log_ratio", "split_merged", "CrownPool", "crown_pools", "plain_cloud", "dataset_pools", "CrownAugment", "CrownClassifier", "fit_crown_model", "load_crown_model",
]

#: class index → FDI number (index 0: not a crown)
CROWN_FDI = np.array(all_labels(), dtype=np.int64)
N_CLASSES = len(CROWN_FDI)
#: the crown network's files in a model directory (weights; parameters and training record)
CROWN_FILE = "crowns.pt"
_META_FILE = "crowns.json"
_SCALE_MM = 10.0  # point coordinates are divided by this (crowns are ~5-12 mm wide)
_POOL_MM = 2.5  # faces up to this far outside a crown are kept for dilation and slivers
_LUT = np.zeros(100, dtype=np.int64)
_LUT[CROWN_FDI[1:]] = np.arange(1, N_CLASSES)
#: the class of the mirrored crown (side swapped)
MIRROR_CLASS = _LUT[mirror(CROWN_FDI)]
MIRROR_CLASS[0] = 0


def crown_class(fdi: np.ndarray) -> np.ndarray:
    """Class index of FDI numbers (0 for gingiva or anything that is not a permanent tooth)."""
    return _LUT[np.clip(np.asarray(fdi, dtype=np.int64), 0, 99)]


def local_frames(tangents: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations whose rows are the tooth-local x (the tangent), y (z × x) and z axes."""
    t = np.asarray(tangents, dtype=np.float64)
    k = len(t)
    r = np.zeros((k, 3, 3))
    r[:, 0, :2] = t
    r[:, 1, 0], r[:, 1, 1] = -t[:, 1], t[:, 0]
    r[:, 2, 2] = 1.0
    return r


def crown_cloud(tri: np.ndarray, normals: np.ndarray, areas: np.ndarray, centre: np.ndarray, rot: np.ndarray,
                n_points: int, rng: np.random.Generator) -> np.ndarray:
    """(6, n) float32: ``n`` points drawn uniformly by area on the triangles ``tri`` (M, 3, 3) and
    their faces' ``normals``, in the frame ``rot`` (3, 3) centred at ``centre`` (3,), coordinates in
    units of 10 mm."""
    p = areas / areas.sum()
    idx = rng.choice(len(tri), size=n_points, p=p)
    u, v = rng.random((2, n_points))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[idx]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    out = np.empty((6, n_points), dtype=np.float32)
    out[:3] = (rot @ (pts - centre).T) / _SCALE_MM
    out[3:] = rot @ normals[idx].T
    return out


@dataclass
class CrownPool:
    """One crown of a labelled scan and the faces around it, for augmented sampling.

    ``tri`` (M, 3, 3), ``normals`` (M, 3), ``areas`` (M,) of the crown's faces and of those within
    :data:`_POOL_MM` of it; ``signed`` (M,) the distance (mm) to the crown's border, negative
    inside; ``kind`` (M,) 0 the crown, 1 gingiva, 2 another tooth; ``tangent`` (2,) the arch's
    direction at the crown; ``cls`` its class (:data:`CROWN_FDI`)."""

    tri: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    signed: np.ndarray
    kind: np.ndarray
    tangent: np.ndarray
    cls: int


def _pool(mesh: Mesh, labels: np.ndarray, own: np.ndarray, tangent: np.ndarray, cls: int) -> CrownPool:
    """The :class:`CrownPool` of the faces ``own`` (bool (F,)) of a labelled mesh."""
    c = mesh.face_centroids
    lo, hi = c[own].min(0) - _POOL_MM, c[own].max(0) + _POOL_MM
    near = np.flatnonzero(np.all((c >= lo) & (c <= hi), axis=1))
    inside = own[near]
    signed = np.empty(len(near))
    signed[~inside] = cKDTree(c[near[inside]]).query(c[near[~inside]])[0]
    signed[inside] = -cKDTree(c[near[~inside]]).query(c[near[inside]])[0] if (~inside).any() else -np.inf
    keep = signed <= _POOL_MM
    f = near[keep]
    kind = np.where(own[f], 0, np.where(labels[f] > 0, 2, 1)).astype(np.int8)
    return CrownPool(mesh.triangles[f].astype(np.float32), mesh.face_normals[f].astype(np.float32),
                     mesh.face_areas[f].astype(np.float32), signed[keep].astype(np.float32), kind,
                     np.asarray(tangent, dtype=np.float64), int(cls))


def crown_pools(mesh: Mesh, labels: np.ndarray, negatives: int = 2, seed: int = 0) -> list[CrownPool]:
    """Pools of every ground-truth crown of a canonical-frame mesh with FDI face ``labels``, and
    ``negatives`` gingiva patches (3–6 mm from a crown, 4–6 mm across) as "not a crown"."""
    lab = np.asarray(labels, dtype=np.int64)
    ids, cent = arch_order(mesh, np.where(crown_class(lab) > 0, lab, 0))
    tangents = chain_tangents(cent[:, :2])
    pools = [_pool(mesh, lab, lab == i, t, int(crown_class(i))) for i, t in zip(ids, tangents)]
    gum = np.flatnonzero(lab == 0)
    if len(ids) == 0 or len(gum) == 0:
        return pools
    c = mesh.face_centroids
    d = cKDTree(c[lab > 0]).query(c[gum])[0]
    seeds = gum[(d > 3.0) & (d < 6.0)]
    rng = np.random.default_rng(seed)
    for s in rng.choice(seeds, size=min(negatives, len(seeds)), replace=False):
        patch = np.linalg.norm(c - c[s], axis=1) < rng.uniform(2.0, 3.0)
        patch &= lab == 0
        ang = rng.uniform(0, 2 * np.pi)
        pools.append(_pool(mesh, lab, patch, np.array([np.cos(ang), np.sin(ang)]), 0))
    return pools


@dataclass
class CrownAugment:
    """What makes a ground-truth crown look like a predicted one:
    its border moved by up to ``border_mm`` (eroded or dilated), with probability ``sliver_p`` a
    sliver of the neighbouring tooth up to ``sliver_mm`` attached, up to ``drop`` of its surface
    cut off on one side, a rotation about the occlusal axis of up to ``turn_deg``, a scale of up
    to ±``scale``, and with probability ``mirror_p`` the crown mirrored (its side swapped)."""

    border_mm: float = 1.0
    sliver_p: float = 0.3
    sliver_mm: float = 2.0
    drop: float = 0.2
    turn_deg: float = 20.0
    scale: float = 0.1
    mirror_p: float = 0.5

    def __call__(self, pool: CrownPool, n_points: int, rng: np.random.Generator) -> tuple[np.ndarray, int]:
        """One augmented cloud (6, n) of ``pool`` and its class."""
        r = rng.uniform(-self.border_mm, self.border_mm)
        sliver = rng.uniform(0.5, self.sliver_mm) if rng.random() < self.sliver_p else r
        take = np.where(pool.kind == 2, pool.signed < sliver, pool.signed < r)
        if not (take & (pool.kind == 0)).any():
            take = pool.kind == 0
        if self.drop > 0 and rng.random() < 0.5:  # cut a cap off one side
            ang = rng.uniform(0, 2 * np.pi)
            s = pool.tri[:, :, :2].mean(1) @ np.array([np.cos(ang), np.sin(ang)])
            cut = np.quantile(s[take], 1.0 - rng.uniform(0, self.drop))
            take &= s <= cut
        a = rng.uniform(-1, 1) * np.deg2rad(self.turn_deg)
        t = pool.tangent
        t = np.array([t[0] * np.cos(a) - t[1] * np.sin(a), t[0] * np.sin(a) + t[1] * np.cos(a)])
        rot = local_frames(t[None])[0]
        cloud = _pool_cloud(pool, take, rot, n_points, rng)
        cloud[:3] *= 1.0 + rng.uniform(-self.scale, self.scale)
        cls = pool.cls
        if rng.random() < self.mirror_p:
            cloud[0] *= -1
            cloud[3] *= -1
            cls = int(MIRROR_CLASS[cls])
        return cloud, cls


def plain_cloud(pool: CrownPool, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """The crown of a pool as the pipeline would see a perfect instance (no augmentation)."""
    return _pool_cloud(pool, pool.kind == 0, local_frames(pool.tangent[None])[0], n_points, rng)


def _pool_cloud(pool: CrownPool, take: np.ndarray, rot: np.ndarray, n_points: int,
                rng: np.random.Generator) -> np.ndarray:
    """:func:`crown_cloud` of the faces ``take`` of a pool, centred at their area-weighted centroid."""
    areas = pool.areas[take].astype(np.float64)
    centre = (pool.tri[take].mean(1) * areas[:, None]).sum(0) / areas.sum()
    return crown_cloud(pool.tri[take], pool.normals[take], areas, centre, rot, n_points, rng)


class CrownClassifier:
    """The crown network as an estimator (module docstring).

    Parameters
    ----------
    arch : ``"pointnet"`` or ``"edgeconv"`` (:mod:`toothseg.nets.crownnet`).
    n_points : points drawn on each crown.
    epochs, batch_size, lr : Adam with a cosine schedule; the epoch with the best accuracy on the
        validation crowns is kept.
    augment : :class:`CrownAugment`.
    seed : seeds the sampling, the augmentations and the weights.
    """

    def __init__(self, arch: str = "pointnet", n_points: int = 512, epochs: int = 30, batch_size: int = 32,
                 lr: float = 2e-3, augment: CrownAugment | None = None, seed: int = 0) -> None:
        self.arch = arch
        self.n_points = n_points
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.augment = augment if augment is not None else CrownAugment()
        self.seed = seed
        self.net_ = None
        self.history_: list[dict] = []

    def _build(self):
        from .nets.crownnet import build_crown_net

        return build_crown_net(self.arch, N_CLASSES)

    def fit(self, train: Iterable[CrownPool], val: Iterable[CrownPool] = (), progress: bool = True) -> "CrownClassifier":
        """Train on ``train`` pools (:func:`crown_pools` of the train scans), select on ``val``."""
        import torch
        from rich.progress import track

        train, val = list(train), list(val)
        rng = np.random.default_rng(self.seed)
        torch.manual_seed(self.seed)
        net = self._build()
        opt = torch.optim.Adam(net.parameters(), lr=self.lr, weight_decay=1e-4)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(self.epochs, 1))
        xv = np.stack([plain_cloud(p, self.n_points, np.random.default_rng(i)) for i, p in enumerate(val)]) if val else None
        yv = np.array([p.cls for p in val])
        best, best_state = -1.0, None
        loss_fn = torch.nn.CrossEntropyLoss(label_smoothing=0.05)
        epochs = track(range(self.epochs), description="crown network", disable=not progress)
        for epoch in epochs:
            t0 = time.perf_counter()
            samples = [self.augment(p, self.n_points, rng) for p in train]
            x = torch.from_numpy(np.stack([s[0] for s in samples]))
            y = torch.from_numpy(np.array([s[1] for s in samples], dtype=np.int64))
            order = torch.from_numpy(rng.permutation(len(samples)))
            net.train()
            total = 0.0
            for s in range(0, len(order) - 1, self.batch_size):
                b = order[s : s + self.batch_size]
                if len(b) < 2:
                    continue
                opt.zero_grad()
                loss = loss_fn(net(x[b]), y[b])
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(b)
            sched.step()
            row = {"epoch": epoch + 1, "loss": total / len(order), "seconds": time.perf_counter() - t0}
            if xv is not None:
                pred = self._proba(net, xv).argmax(1)
                row["val_acc"] = float((pred == yv).mean())
                row["val_type_acc"] = float((CROWN_FDI[pred] % 10 == CROWN_FDI[yv] % 10).mean())
            self.history_.append(row)
            score = row.get("val_acc", -float(row["loss"]))
            if score > best:
                best, best_state = score, {k: v.clone() for k, v in net.state_dict().items()}
        net.load_state_dict(best_state)
        self.net_ = net.eval()
        return self

    @staticmethod
    def _proba(net, x: np.ndarray, batch: int = 256) -> np.ndarray:
        import torch

        net.eval()
        with torch.no_grad():
            return np.concatenate([torch.softmax(net(torch.from_numpy(x[s : s + batch])), 1).numpy()
                                   for s in range(0, len(x), batch)]) if len(x) else np.zeros((0, N_CLASSES))

    def predict_clouds(self, clouds: np.ndarray) -> np.ndarray:
        """(K, 33) class probabilities of K clouds (K, 6, n)."""
        x = np.ascontiguousarray(clouds, dtype=np.float32)
        if hasattr(self.net_, "probabilities"):  # loaded for inference, without torch
            return self.net_.probabilities(x).astype(np.float64)
        return self._proba(self.net_, x).astype(np.float64)

    def predict_proba(self, mesh: Mesh, inst: np.ndarray, ids: np.ndarray, centroids: np.ndarray,
                      tangents: np.ndarray | None = None) -> np.ndarray:
        """(K, 33) class probabilities of the instances ``ids`` (arch order, their ``centroids``
        (K, 3)) of the instance labelling ``inst`` (F,) of a canonical-frame mesh; their frames'
        ``tangents`` (K, 2) default to the chain's (:func:`chain_tangents`)."""
        inst = np.asarray(inst, dtype=np.int64)
        t = chain_tangents(np.asarray(centroids)[:, :2]) if tangents is None else np.asarray(tangents)
        rots = local_frames(t)
        rng = np.random.default_rng(self.seed)
        tri, nrm, area = mesh.triangles, mesh.face_normals, mesh.face_areas
        order = np.argsort(inst, kind="stable")
        bounds = np.searchsorted(inst[order], np.r_[ids, ids + 1].reshape(2, -1))
        clouds = []
        for (a, b), c, r in zip(bounds.T, centroids, rots):
            f = order[a:b]
            clouds.append(crown_cloud(tri[f], nrm[f], area[f], c, r, self.n_points, rng))
        return self.predict_clouds(np.stack(clouds)) if clouds else np.zeros((0, N_CLASSES))

    # ------------------------------------------------------------------ storage
    def params(self) -> dict:
        return {"arch": self.arch, "n_points": self.n_points, "epochs": self.epochs, "batch_size": self.batch_size,
                "lr": self.lr, "augment": asdict(self.augment), "seed": self.seed}

    def save(self, directory: str | Path, meta: dict | None = None) -> Path:
        """Write ``crowns.pt`` and ``crowns.json`` (parameters, training history, ``meta``) into ``directory``."""
        import torch

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f".{CROWN_FILE}.tmp"
        torch.save(self.net_.state_dict(), tmp)
        tmp.replace(d / CROWN_FILE)
        write_text_atomic(d / _META_FILE, json.dumps({"params": self.params(), "history": self.history_,
                                                      **(meta or {})}, indent=1) + "\n")
        return d

    @classmethod
    def load(cls, directory: str | Path, inference: bool = False) -> "CrownClassifier":
        """The crown network saved in ``directory``; with ``inference``, a PointNet is evaluated in
        NumPy (:class:`toothseg.nets.inference.NumpyPointNet`: no torch import)."""
        d = Path(directory)
        with reading(d / _META_FILE):
            doc = json.loads((d / _META_FILE).read_text())
            params = dict(doc["params"])
            params["augment"] = CrownAugment(**params["augment"])
            model = cls(**params)
        model.history_ = doc.get("history", [])
        with reading(d / CROWN_FILE):
            if inference and model.arch == "pointnet":
                from .nets.inference import NumpyPointNet, read_state_dict

                model.net_ = NumpyPointNet(read_state_dict(d / CROWN_FILE), N_CLASSES)
                return model
            import torch

            net = model._build()
            net.load_state_dict(torch.load(d / CROWN_FILE, weights_only=True))
        model.net_ = net.eval()
        return model


def load_crown_model(model: str | Path | None = None, inference: bool = False) -> CrownClassifier | None:
    """The crown network of a model directory (or bundled model by name; default: the bundled
    default), the bundled default's where the directory has none, None where neither has one
    (``inference``: :meth:`CrownClassifier.load`)."""
    from .nets.predict import model_file

    f = model_file(model, CROWN_FILE)
    return None if f is None else CrownClassifier.load(f.parent, inference)


def dataset_pools(data: str | Path | Sequence[str | Path], split: str, sources: list[str] | None = None,
                  seed: int = 0, partial: bool = False) -> list[CrownPool]:
    """:func:`crown_pools` of every scan of one split of the data folders (:class:`toothseg.data.SharedDataset`),
    each in its canonical frame (:func:`toothseg.orient.canonical_frame`); with ``partial``, also of one partial
    arch of each scan in its own frame (the crop of ``toothseg train --augment partial``,
    :class:`toothseg.nets.meshaug.Partial`'s draw: a crop's chain ends and frame are its own)."""
    from rich.progress import track

    from .data import SharedDataset
    from .nets.meshaug import variant_rng
    from .orient import canonical_frame
    from .synth.partial import random_crop

    ds = SharedDataset(data, split=split, source=sources)
    pools: list[CrownPool] = []
    for i, it in enumerate(track(ds, description=f"crowns ({split})", total=len(ds), transient=True)):
        pools += crown_pools(canonical_frame(it.mesh).apply(it.mesh), it.labels, seed=seed + i)
        if partial:
            mesh, labels = random_crop(it.mesh, np.asarray(it.labels), variant_rng(seed, "partial", it.name))
            pools += crown_pools(canonical_frame(mesh, accept_round=True).apply(mesh), labels, seed=seed + i)
    return pools


def fit_crown_model(data: str | Path | Sequence[str | Path], sources: list[str] | None = None,
                    partial: bool = False, **params) -> CrownClassifier:
    """:meth:`CrownClassifier.fit` on the train split's crowns of the data folders (with ``partial``, also
    of a partial arch of each train scan, :func:`dataset_pools`), selected on the val split's (optionally of
    some sources only)."""
    return CrownClassifier(**params).fit(dataset_pools(data, "train", sources, partial=partial),
                                         dataset_pools(data, "val", sources))


def crown_candidates(mesh: Mesh, types: np.ndarray, p_tooth: np.ndarray, min_prob: float = 0.15,
                     min_area: float = 10.0, reach_mm: float = 8.0) -> np.ndarray:
    """(F,) candidate ids 1..C (0 elsewhere): connected regions of the faces that the label
    optimisation left gingiva (``types`` 0) but the teeth/gingiva network gives at least ``min_prob``
    of being tooth, of at least ``min_area`` mm², within ``reach_mm`` of a tooth (e.g. a
    partly erupted third molar behind the second molar)."""
    types = np.asarray(types)
    cand = tooth_instances(mesh, ((types == 0) & (np.asarray(p_tooth) >= min_prob)).astype(np.int64), min_area=0.0)
    if not cand.any() or not (types > 0).any():
        return np.zeros(mesh.n_faces, dtype=np.int64)
    area = np.bincount(cand, weights=mesh.face_areas)
    c = mesh.face_centroids
    dist = np.full(len(area), np.inf)
    inside = cand > 0  # only the candidates' faces are measured
    np.minimum.at(dist, cand[inside], cKDTree(c[types > 0]).query(c[inside])[0])
    keep = (area >= min_area) & (dist <= reach_mm)
    keep[0] = False
    lut = np.zeros(len(area), dtype=np.int64)
    lut[keep] = np.arange(1, keep.sum() + 1)
    return lut[cand]


def recover_crowns(model: CrownClassifier, mesh: Mesh, types: np.ndarray, p_tooth: np.ndarray,
                   accept: float = 0.5, end_depth_mm: float = 30.0) -> np.ndarray:
    """The type labelling with the :func:`crown_candidates` that the crown network reads as a
    crown (P(crown) ≥ ``accept``) made teeth of its most likely type; the others stay gingiva.
    A candidate beyond the last tooth of either end of the arch is read only when that tooth lies
    less than ``end_depth_mm`` behind the most anterior tooth (canonical y; inf: every candidate):
    behind a side's molars the candidates were mostly the retromolar pads of plaster casts, which
    the crown network reads as third molars at 0.96-0.99, while behind a side that stops at its
    premolars they are molars the label optimisation missed (docs/RESULTS.md, "Missed crowns")."""
    cand = crown_candidates(mesh, types, p_tooth)
    if not cand.any():
        return types
    inst = tooth_instances(mesh, types)
    k = int(inst.max())
    lab = np.where(cand > 0, cand + k, inst)
    ids, cent = arch_order(mesh, lab)
    tangents = chain_tangents(cent[:, :2])
    new = ids > k
    teeth = np.flatnonzero(~new)
    if len(teeth):
        pos, front = np.arange(len(ids)), cent[teeth, 1].max()
        for end, beyond in ((teeth[0], pos < teeth[0]), (teeth[-1], pos > teeth[-1])):
            if front - cent[end, 1] >= end_depth_mm:
                new &= ~beyond
        if not new.any():
            return types
    p = model.predict_proba(mesh, lab, ids[new], cent[new], tangents[new])
    p_crown = 1.0 - p[:, 0]
    by_type = np.stack([p[:, CROWN_FDI % 10 == t].sum(1) for t in range(1, 9)], axis=1)
    out = np.asarray(types).copy()
    for i, pc, bt in zip(ids[new], p_crown, by_type):
        if pc >= accept:
            out[lab == i] = int(bt.argmax()) + 1
    return out


def cut_log_ratio(model: CrownClassifier, mesh: Mesh, inst: np.ndarray, i: int) -> tuple[float, np.ndarray]:
    """Instance ``i`` of ``inst`` (F,) cut in two (Eq. 13-15, :func:`toothseg.teeth.cut_in_two`): the log of the
    product of the two parts' best class probabilities over the whole's (> 0: the crown network reads two
    crowns more likely than one), and the labelling with the cut (the new part numbered after the others);
    −inf and ``inst`` where the cut's smaller part holds under :data:`toothseg.teeth.MIN_PART` of the area."""
    faces = np.flatnonzero(inst == i)
    part, share = cut_in_two(mesh, inst == i)
    if share < MIN_PART:
        return -np.inf, inst
    lab = inst.copy()
    lab[faces[part == 1]] = new = int(inst.max()) + 1
    best = []
    for labels, want in ((inst, (i,)), (lab, (i, new))):
        ids, cent = arch_order(mesh, labels)
        at = np.flatnonzero(np.isin(ids, want))
        p = model.predict_proba(mesh, labels, ids[at], cent[at], chain_tangents(cent[:, :2])[at])
        best.append(np.log(p[:, 1:].max(1)).sum())
    return float(best[1] - best[0]), lab


def split_merged(model: CrownClassifier, mesh: Mesh, inst: np.ndarray, jaw: Jaw, tau1: float = TAU1) -> np.ndarray:
    """(F,) instance ids with every instance broader than ``tau1`` × the mean breadth of ``jaw``'s first
    premolar cut in two where the crown network reads the two parts as two crowns more likely than the whole
    as one (:func:`cut_log_ratio` > 0). Two premolars joined and typed as a molar lie within a molar's
    breadth, so :func:`toothseg.teeth.split_sticky`'s test passes them (docs/RESULTS.md, "Merged crowns")."""
    out = np.asarray(inst, dtype=np.int64).copy()
    for i in np.unique(out[out > 0]):
        if breadth_axis(mesh, np.flatnonzero(out == i))[2] > tau1 * DEFAULT_BREADTH[jaw][4]:
            ratio, cut = cut_log_ratio(model, mesh, out, int(i))
            if ratio > 0:
                out = cut
    return out
