"""The whole trip of one scan (paper Fig. 1), wired once.

``io.read → (a large scan: pre-decimation) → orient → regions → simplify → features → nets →
graphcut (teeth/gingiva, then types) → teeth (instances, sticky split, FDI numbering) →
simplify.backproject → refine``.
:class:`Segmenter` holds the parameters; :meth:`Segmenter.segment` returns a
:class:`Segmentation` whose labels are on the input's own faces, in the input's order.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .crowns import CrownClassifier, load_crown_model, recover_crowns
from .doubt import ReviewModel, load_review_model, scan_signals
from .errors import InputError
from .fdi import Jaw, fdi_from, left_sign
from .features import FaceFeatures, poisson_select
from .graphcut import LabelOptimizer
from .mesh import Mesh
from .nets import NetBundle, load_model, predict_proba
from .numbering import ArchModel, load_arch_model, number_teeth
from .orient import Frame, JawDetector, canonical_frame, resolve_jaw
from .refine import refine_full_resolution
from .simplify import DEFAULT_PRE_DECIMATE, Simplifier, nearest_faces, neighbours, spread
from .teeth import fdi_probabilities
from .validate import check_scan

__all__ = ["Segmentation", "Segmenter", "segment_file", "crown_lift", "MIN_CROWN_LIFT", "MESH_FORMATS"]


@dataclass
class Segmentation:
    """Result for one scan.

    ``labels`` (F,) FDI per input face (0 = gingiva), ``confidence`` (F,) the probability of each
    face's label, ``jaw``, the canonical ``frame``, ``stages`` (F,) labels after each stage on the
    input faces (``cnn``, ``graphcut``, ``sticky``, ``refined``), ``timings`` in seconds and the
    ``repairs``: those of :func:`toothseg.validate.check_scan` and a turned-over frame. From the numbering
    (:class:`toothseg.numbering.ArchModel`): ``jaw_probability``, ``tooth_confidence`` (FDI → the
    posterior of its number), ``scan_confidence`` (the probability of the whole numbering, jaw
    included); from :class:`toothseg.doubt.ReviewModel`: ``doubt``, the probability that some tooth
    is misnumbered, and ``needs_review`` (that doubt over the review model's threshold), and the
    ``doubt_signals`` it read (:func:`toothseg.doubt.scan_signals`).
    """

    labels: np.ndarray
    confidence: np.ndarray
    jaw: Jaw
    frame: Frame
    n_simplified: int
    stages: dict[str, np.ndarray] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    repairs: tuple[str, ...] = ()
    jaw_probability: float = 1.0
    tooth_confidence: dict[int, float] = field(default_factory=dict)
    scan_confidence: float = 1.0
    doubt: float = 0.0
    needs_review: bool = False
    doubt_signals: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def teeth(self) -> list[int]:
        """FDI numbers found."""
        return sorted(int(t) for t in np.unique(self.labels[self.labels > 0]))

    @property
    def review(self) -> dict:
        """The numbering's confidence as written to the JSON output."""
        found = set(self.teeth)
        return {"needs_review": self.needs_review, "doubt": round(self.doubt, 4),
                "confidence": round(self.scan_confidence, 4),
                "jaw_probability": round(self.jaw_probability, 4),
                "tooth_confidence": {str(k): round(v, 4) for k, v in sorted(self.tooth_confidence.items())
                                     if k in found}}


FEATURE_NEIGHBOURS = 3
"""Described faces whose probabilities a face takes with ``feature_spacing`` (inverse-distance weighted)."""

FEATURE_SPACING_MM = (1.0, 0.6)
"""The default ``feature_spacing``: on ios3d/001_upper 3,324 of 16,000 faces described, then 1,044 of the disputed
ones (every disputed face after 1.2 mm, the earlier default: 2,457 + 2,697). Val + test within 0.3 points of every
face described, and no molar called a premolar in ≥ 98 % of the atypical cases; each spacing pair measured by the
warm 16k call, end to end and on the atypical cases (docs/RESULTS.md, "Speed (per stage)")."""


class Segmenter:
    """Segment and number a dental scan.

    Parameters
    ----------
    model : a :class:`toothseg.nets.NetBundle`, a model directory, or None for the bundled model; the
        chain model, crown network and review model are read from the same directory (a file it lacks:
        the bundled default's).
    target_faces : faces of the simplified mesh the networks see (None: the simplifier's default,
        the resolution the bundled model was trained at); scans at or below it are not simplified.
    simplify_mode : ``"boundary"`` (Section 4.1) or ``"uniform"``.
    lam_teeth, lam_types : λ of Eq. 8 after the teeth/gingiva and the tooth-type networks.
    refine : run the full-resolution refinement (Sections 4.5–4.6).
    min_tooth_prob : the tooth-type network runs only on faces at least this likely to be a
        tooth (the others cannot become teeth in the graph cut except at its margins).
    arch : the whole-arch numbering model (:class:`toothseg.numbering.ArchModel`), a model
        directory holding one, or None: the one stored with ``model`` (else the bundled default's).
    crowns : the crown network (:class:`toothseg.crowns.CrownClassifier`), a model directory
        holding one, None: the one stored with ``model`` (else the bundled default's), or False: none
        (the numbering from the face types alone).
    review : the review flag's model (:class:`toothseg.doubt.ReviewModel`), a model directory holding
        one, or None: the one stored with ``model`` (else the bundled default's).
    pre_decimate : scans above this many × ``target_faces`` are first brought down to that many by
        a plain quadric collapse (:meth:`toothseg.simplify.Simplifier.pre_decimated`; large scans
        only, not exact), which the orientation and the simplification then start from; None: off.
    feature_spacing : coarse to fine, the spacings (mm) of the passes of the features and networks:
        the first describes a Poisson-disc subset of the networks' mesh's faces, centroids that far
        apart; every face not described takes the inverse-distance-weighted probabilities of its
        ``FEATURE_NEIGHBOURS`` nearest described faces, and each later pass describes a Poisson-disc
        subset of the faces where those disagree (:func:`disputed`: near a boundary); a spacing of 0
        describes every face of its pass (not exact; default :data:`FEATURE_SPACING_MM`); None: every face.
    """

    def __init__(
        self,
        model: NetBundle | str | Path | None = None,
        target_faces: int | None = None,
        simplify_mode: str = "boundary",
        lam_teeth: float = 20.0,
        lam_types: float = 100.0,
        refine: bool = True,
        min_tooth_prob: float = 0.02,
        arch: ArchModel | str | Path | None = None,
        crowns: CrownClassifier | str | Path | bool | None = None,
        review: ReviewModel | str | Path | None = None,
        pre_decimate: float | None = DEFAULT_PRE_DECIMATE,
        feature_spacing: Sequence[float] | None = FEATURE_SPACING_MM,
    ) -> None:
        self.model = model
        #: where every file of the model is read from (networks, arch, crowns, review): the directory
        #: or bundled name the user gave, or the one a given NetBundle came from; None: the bundled default
        self.model_dir = model.directory if isinstance(model, NetBundle) else model
        self.target_faces = target_faces
        self.simplify_mode = simplify_mode
        self.lam_teeth = lam_teeth
        self.lam_types = lam_types
        self.refine = refine
        self.min_tooth_prob = min_tooth_prob
        self.arch = arch
        self.crowns = crowns
        self.review = review
        self.pre_decimate = pre_decimate
        self.feature_spacing = None if feature_spacing is None else tuple(float(x) for x in feature_spacing)

    def _bundle(self) -> NetBundle:
        if not isinstance(self.model, NetBundle):
            self.model = load_model(self.model, inference=True)
        return self.model

    def _arch(self) -> ArchModel:
        if not isinstance(self.arch, ArchModel):
            self.arch = load_arch_model(self.arch if self.arch is not None else self.model_dir)
        return self.arch

    def _review(self) -> ReviewModel:
        if not isinstance(self.review, ReviewModel):
            self.review = load_review_model(self.review if self.review is not None else self.model_dir)
        return self.review

    def _crowns(self) -> CrownClassifier | None:
        if self.crowns is False:
            return None
        if not isinstance(self.crowns, CrownClassifier):
            where = self.crowns if self.crowns not in (None, True) else self.model_dir
            self.crowns = load_crown_model(where, inference=True) or False
        return self.crowns or None

    def segment(
        self,
        mesh: Mesh,
        jaw: str | None = "auto",
        progress: Callable[[str], None] | None = None,
    ) -> Segmentation:
        """Labels for every face of ``mesh`` (any pose, millimetres). ``progress`` is called with
        the name of each stage as it starts. The mesh first passes :func:`toothseg.validate.check_scan`
        (an :class:`~toothseg.errors.InputError`, or repairs whose labels reach every input face)."""
        checked = check_scan(mesh)
        seg = self._segment(checked.mesh, jaw, progress)
        return replace(
            seg, labels=checked.to_input(seg.labels), confidence=checked.to_input(seg.confidence),
            stages={k: checked.to_input(v) for k, v in seg.stages.items()}, repairs=checked.repairs + seg.repairs,
        )

    def _segment(self, mesh: Mesh, jaw: str | None, progress: Callable[[str], None] | None) -> Segmentation:
        """The stages on a checked mesh."""
        marks: list[tuple[str, float]] = []

        def step(name: str) -> None:
            marks.append((name, time.perf_counter()))
            if progress and name != "done":
                progress(name)

        step("orient")
        coarse = self._simplifier().pre_decimated(mesh)  # a large scan: oriented and simplified from fewer faces
        frame = canonical_frame(coarse, accept_round=True)  # a round crop is told from a dome by its teeth

        def in_frame(f: Frame) -> tuple[Mesh, Mesh]:
            """The scan and the mesh to simplify (the same one unless pre-decimated), in frame ``f``."""
            moved = f.apply(mesh)
            return moved, moved if coarse is mesh else f.apply(coarse)

        full, work = in_frame(frame)
        given = resolve_jaw(full, jaw) if jaw not in ("auto", None) else None
        p_upper = _upper_prior(full, given)

        small, p_teeth, p_type = self._networks(work, step)
        notes: tuple[str, ...] = ()
        lift = crown_lift(small, p_teeth[:, 1])
        if lift < MIN_CROWN_LIFT:  # the frame's occlusal direction may be reversed: try the other way up
            turned = replace(frame, matrix=_TURN @ frame.matrix)
            t_full, t_work = in_frame(turned)
            t_small, t_teeth, t_type = self._networks(t_work, step)
            t_lift = crown_lift(t_small, t_teeth[:, 1])
            if t_lift > lift:
                notes = (f"occlusal direction reversed by the orientation and turned over (the teeth sit "
                         f"{t_lift:.1f} mm above the gingiva that way, {lift:.1f} mm the first way)",)
                frame, full, small, p_teeth, p_type = turned, t_full, t_small, t_teeth, t_type
                p_upper = _upper_prior(full, given)
        simplified = small is not full  # then labels return to the input's faces by back-projection

        step("graphcut")
        teeth = LabelOptimizer(lam=self.lam_teeth).fit_predict(small, p_teeth) == 1
        # tooth types on tooth faces only: gingiva is a fixed ninth label acting as the border
        p9 = np.concatenate([np.zeros((small.n_faces, 1)), p_type], axis=1)
        p9[~teeth] = np.eye(9)[0]
        types = LabelOptimizer(lam=self.lam_types).fit_predict(small, p9, free=teeth)
        crowns = self._crowns()
        if crowns is not None:  # regions left gingiva that are shaped like a crown
            step("crowns")
            types = recover_crowns(crowns, small, types, p_teeth[:, 1])

        step("numbering")
        num = number_teeth(self._arch(), small, types, p_type, jaw_prior=p_upper, jaw=given, crowns=crowns)
        jaw_, fdi_small = num.jaw, num.labels
        if frame.round_layer and len(np.unique(fdi_small[fdi_small > 0])) < 2:
            raise InputError("no dental arch found: the crown layer surrounds its centre in every direction "
                             "and fewer than two teeth were found")
        signals, review = scan_signals(num), self._review()
        doubt = float(review.predict_proba(signals)[0])
        classes, probs = fdi_probabilities(small, fdi_small, p_teeth[:, 1], p_type, jaw_)
        side = small.face_centroids[:, 0] * left_sign(jaw_) > 0
        cnn = fdi_from(jaw_, side, np.where(p_teeth.argmax(1) == 1, p_type.argmax(1) + 1, 0))

        step("backproject")
        near = nearest_faces(small, full) if simplified else slice(None)  # Section 4.5, one query for all
        to_full = lambda v: np.asarray(v)[near]  # noqa: E731
        labels = to_full(fdi_small)
        probs_full = to_full(probs)
        stages = {"cnn": to_full(cnn), "graphcut": to_full(fdi_from(jaw_, side, types)), "sticky": labels}

        if self.refine:
            step("refine")
            labels = refine_full_resolution(full, labels, probs_full, classes)
            stages["refined"] = labels
        conf = probs_full[np.arange(full.n_faces), np.searchsorted(classes, labels).clip(0, len(classes) - 1)]
        step("done")
        timings: dict[str, float] = {}
        for (name, t0), (_, t1) in zip(marks, marks[1:]):
            timings[name] = timings.get(name, 0.0) + t1 - t0
        return Segmentation(labels.astype(np.int64), conf, jaw_, frame, small.n_faces, stages, timings, notes,
                            jaw_probability=num.p_jaw, scan_confidence=num.confidence, doubt=doubt,
                            needs_review=doubt > review.threshold_,
                            doubt_signals=signals,
                            tooth_confidence=num.per_fdi())

    def _simplifier(self) -> Simplifier:
        """The :class:`~toothseg.simplify.Simplifier` of these parameters."""
        return Simplifier(mode=self.simplify_mode, target_faces=self.target_faces, pre_decimate=self.pre_decimate)

    def _networks(self, mesh: Mesh, step: Callable[[str], None]) -> tuple[Mesh, np.ndarray, np.ndarray]:
        """Simplify (Section 4.1), features (4.2), networks (4.3) on a canonical-frame mesh (the
        scan, or a large scan's :meth:`~toothseg.simplify.Simplifier.pre_decimated` mesh): the
        networks' mesh and its teeth/gingiva (F, 2) and tooth-type (F, 8) probabilities."""
        step("simplify")
        small = self._simplifier().network_mesh(mesh)
        bundle = self._bundle()
        feats = FaceFeatures(small, bundle.blocks, bundle.feature_version)

        def described(faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
            step("features")
            f = feats(faces)
            step("networks")
            return predict_proba(bundle, small, f, self.min_tooth_prob, faces)

        if self.feature_spacing is None:
            return (small, *described(None))
        c = small.face_centroids
        done = np.zeros(small.n_faces, dtype=bool)  # faces described so far
        p_teeth = np.zeros((small.n_faces, 2), dtype=np.float32)
        p_type = np.zeros((small.n_faces, 8), dtype=np.float32)
        todo = np.arange(small.n_faces)  # the faces the next pass chooses from
        for spacing in self.feature_spacing:
            pick = todo if spacing <= 0 else todo[poisson_select(c[todo], spacing)]
            if len(pick):
                p_teeth[pick], p_type[pick] = described(pick)
                done[pick] = True
            todo = todo[~done[todo]]  # the others take their described neighbours' probabilities
            if not len(todo):
                break
            known = np.flatnonzero(done)
            near, w = neighbours(c[known], c[todo], FEATURE_NEIGHBOURS)
            p_teeth[todo], p_type[todo] = (spread(p[known], near, w) for p in (p_teeth, p_type))
            todo = todo[disputed(p_teeth[known].argmax(1)[near], p_type[known].argmax(1)[near])]
        return small, p_teeth, p_type


def disputed(teeth: np.ndarray, types: np.ndarray) -> np.ndarray:
    """(F,) whether the described faces nearest each face disagree: on teeth/gingiva (``teeth``
    (F, K), their argmaxes), or, all being teeth, on the tooth type (``types`` (F, K))."""
    apart = (teeth != teeth[:, :1]).any(axis=1)
    return apart | ((teeth == 1).all(axis=1) & (types != types[:, :1]).any(axis=1))


#: a frame whose teeth sit less than this (mm) above its gingiva (:func:`crown_lift`) is tried the
#: other way up; on the 72 shared val + test scans the least lift is 4.0 mm (docs/RESULTS.md)
MIN_CROWN_LIFT = 1.0
_TURN = np.diag([-1.0, 1.0, -1.0, 1.0])  # half a turn about the canonical y axis: occlusal reversed


def _upper_prior(mesh: Mesh, given: str | None) -> float:
    """P(upper) for the numbering: 1 or 0 for a jaw the user gave, else the geometric detector's."""
    return 1.0 if given == "upper" else 0.0 if given else JawDetector().proba_upper(mesh)


def crown_lift(mesh: Mesh, p_tooth: np.ndarray) -> float:
    """Area-weighted mean height (z) of the faces more likely tooth than gingiva, minus that of the
    others (mm): crowns point occlusally, so this is positive in a right canonical frame (−inf
    when either set is empty)."""
    t = np.asarray(p_tooth) > 0.5
    a, z = mesh.face_areas, mesh.face_centroids[:, 2]
    if t.all() or not t.any():
        return -np.inf
    return float(np.average(z[t], weights=a[t]) - np.average(z[~t], weights=a[~t]))


MESH_FORMATS = ("ply", "stl", "obj")
"""Formats of ``--tooth-meshes``: PLY and OBJ, and STL (what CAD and aligner software import per tooth)."""


def segment_file(
    path: str | Path, out_dir: str | Path, segmenter: Segmenter, jaw: str | None = "auto",
    progress: Callable[[str], None] | None = None, render: bool = False, viewer: bool = False,
    tooth_meshes: bool = False, mesh_format: str = "ply", report: bool = False,
) -> tuple[Segmentation, list[Path]]:
    """Segment one scan file and write ``OUT_DIR/STEM.ply`` (the input's vertices and faces in
    their order, face ``label`` = FDI, colours, ``confidence``) and ``OUT_DIR/STEM.json``
    (Teeth3DS: per-vertex ``labels`` and ``instances``, the numbering's review keys and the
    ``measurements`` of :func:`toothseg.measure.measure`); with ``render``, also ``OUT_DIR/STEM.png``
    (:func:`toothseg.render.render_views` of the canonical-frame scan); with ``viewer``, also
    ``OUT_DIR/STEM.html`` (:func:`toothseg.viewer.write_viewer`: interactive, offline); with
    ``tooth_meshes``, also ``OUT_DIR/STEM_teeth/STEM_FDI.EXT`` per tooth and ``STEM_gingiva.EXT``
    (their faces, input coordinates, ``mesh_format`` of :data:`MESH_FORMATS`; files there of teeth
    no longer found are removed); with ``report``, also ``OUT_DIR/STEM_report.html``
    (:func:`toothseg.report.write_report`). Returns the result and the files."""
    from .io import read_scan, write_ply, write_teeth3ds_json, write_tooth_meshes
    from .measure import measure

    if mesh_format not in MESH_FORMATS:
        raise InputError(f"mesh format must be one of {', '.join(MESH_FORMATS)}, not {mesh_format!r}")
    p = Path(path)
    scan = read_scan(p)
    try:
        seg = segmenter.segment(scan.mesh, jaw, progress)
    except InputError as e:  # the stages' messages do not know the file
        raise InputError(f"{p}: {e}") from None
    measured = measure(scan.mesh, seg.labels, seg.jaw, seg.frame).to_json()
    out = Path(out_dir)
    stem = p.stem
    written: list[Path] = []
    try:  # every file or none (each one is written atomically)
        written.append(write_ply(out / f"{stem}.ply", scan.mesh, seg.labels, seg.confidence))
        written.append(write_teeth3ds_json(out / f"{stem}.json", scan.mesh, seg.labels, seg.jaw,
                                           scan.id_patient or stem.split("_")[0],
                                           seg.review | {"measurements": measured}))
        title = f"{stem}: {seg.jaw} jaw, {len(seg.teeth)} teeth, numbering confidence {seg.scan_confidence:.2f}"
        title += " — NEEDS REVIEW" if seg.needs_review else ""
        canonical = seg.frame.apply(scan.mesh)
        if render:
            from .render import render_views

            written.append(render_views(canonical, seg.labels, seg.confidence, out / f"{stem}.png", title=title,
                                        jaw=seg.jaw))
        if viewer:
            from .viewer import write_viewer

            written.append(write_viewer(out / f"{stem}.html", canonical, seg.labels, seg.confidence, title))
        if report:
            from .report import REPORT_SUFFIX, write_report

            written.append(write_report(out / f"{stem}{REPORT_SUFFIX}", title, canonical, seg.labels, seg.jaw,
                                        measured, seg.confidence, seg.review))
        if tooth_meshes:
            written += write_tooth_meshes(out / f"{stem}_teeth", stem, scan.mesh, seg.labels, f".{mesh_format}")
    except BaseException:
        for w in written:
            w.unlink(missing_ok=True)
        raise
    if tooth_meshes:  # a tooth found by an earlier run but not now leaves no file behind
        for stale in set((out / f"{stem}_teeth").glob(f"*.{mesh_format}")) - set(written):
            stale.unlink()
    return seg, written
