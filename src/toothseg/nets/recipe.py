"""The training recipe behind ``toothseg train``: the shared scans' manifest splits, cached
features, one normaliser, and the networks of one variant (the hierarchy of Sec. 4.3.1 or a
Table 3 alternative), written as a model directory (:mod:`.predict`) with its validation results.

Variants (Table 3), all on the same features and scans:

- ``two-level``: TGCNN (teeth/gingiva) + TTCNN (8 tooth types, tooth faces only), Table 1 CNN,
  class-balanced face sampling per scan. The bundled model.
- ``guo``: Guo et al. [5] as Xu et al. compare it: one CNN for 17 labels, plain cross-entropy,
  uniform face sampling, without the COORD block (their features are the first 593 dimensions).
  Its network is the Table 1 CNN, which Xu et al. base on [5]'s.
- ``guo-coord``: the same with the COORD block ("[5] + COORD").
- ``wlf``: one-level 17-label CNN with COORD and a class-weighted loss (inverse class frequency).
- ``nn``: the hierarchy with MLPs on the 600-vector instead of CNNs.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ..data import REVIEWED, Item, SharedDataset
from ..errors import InputError
from ..features import BLOCKS, FeatureCache, FeatureNormalizer, block_ranges, fit_normalizer
from ..mesh import Mesh
from ..orient import canonical_frame
from .augment import FeatureAugmenter
from .meshaug import MESH_AUGMENTATIONS, variant_rng
from .evaluate import evaluate_sets, summarize
from .predict import NetBundle, save_model
from .train import FaceSet, Trainer

__all__ = ["Variant", "VARIANTS", "default_cache_dir", "load_sets", "prepare", "train_variant"]


@dataclass(frozen=True)
class Variant:
    """One row of Table 3: architecture, tasks, sampling and loss."""

    name: str
    arch: str
    tasks: tuple[str, ...]
    balanced: bool
    class_weighted: bool
    use_coord: bool


VARIANTS: dict[str, Variant] = {v.name: v for v in (
    Variant("two-level", "cnn", ("teeth", "type"), balanced=True, class_weighted=False, use_coord=True),
    Variant("guo", "cnn", ("fdi17",), balanced=False, class_weighted=False, use_coord=False),
    Variant("guo-coord", "cnn", ("fdi17",), balanced=False, class_weighted=False, use_coord=True),
    Variant("wlf", "cnn", ("fdi17",), balanced=False, class_weighted=True, use_coord=True),
    Variant("nn", "mlp", ("teeth", "type"), balanced=True, class_weighted=False, use_coord=True),
)}

#: default epochs per task (early stopping may end sooner) and faces drawn per scan and epoch
EPOCHS = {"teeth": 6, "type": 8, "fdi17": 4}
FACES_PER_SCAN = 1500
#: faces per val scan for the accuracy written to meta.json (a uniform sample, area-weighted)
EVAL_FACES = 4000
#: faces per scan used to fit the normaliser
NORMALIZER_FACES = 4000


def default_cache_dir() -> Path:
    """``$TOOTHSEG_FEATURE_CACHE``, else ``~/.cache/toothseg/features``."""
    env = os.environ.get("TOOTHSEG_FEATURE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "toothseg" / "features"


DataFolders = str | Path | Sequence[str | Path]
"""One data folder or several: shared data (``manifest.csv``) and reviewed folders
(:func:`toothseg.data.reviewed_entries`: their reviewed scans are train scans)."""


def _canonical_items(root: DataFolders, split: str, sources: Sequence[str] | None = None):
    for item in SharedDataset(root, split=split, source=sources):
        yield item, canonical_frame(item.mesh).apply(item.mesh)


def _variants(item: Item, augment: Sequence[str], seed: int) -> Iterator[tuple[str, Mesh, np.ndarray]]:
    """``(name, mesh, labels)`` of a scan and of its mesh-level variants (:mod:`.meshaug`), in their
    own canonical frames (a trimmed scan finds its frame again, as a user's would)."""
    yield item.name, canonical_frame(item.mesh).apply(item.mesh), np.asarray(item.labels, dtype=np.int64)
    for name in augment:
        mesh, labels = MESH_AUGMENTATIONS[name]()(item.mesh, np.asarray(item.labels, dtype=np.int64),
                                                  variant_rng(seed, name, item.name))
        yield f"{item.name}~{name}", canonical_frame(mesh, accept_round=True).apply(mesh), labels


def load_sets(
    root: DataFolders, split: str, cache: FeatureCache, normalizer: FeatureNormalizer, progress: bool = True,
    sources: Sequence[str] | None = None, augment: Sequence[str] = (), seed: int = 0,
) -> list[FaceSet]:
    """The scans of one manifest split (of ``sources`` only, None: all) as :class:`FaceSet`
    (features normalised, float16), each followed by its ``augment`` variants (:mod:`.meshaug`)."""
    from rich.progress import track

    items = SharedDataset(root, split=split, source=sources)
    sets = []
    for item in track(items, total=len(items), description=f"features ({split})", disable=not progress, transient=True):
        for name, mesh, labels in _variants(item, augment, seed):
            f = normalizer.transform(np.asarray(cache.get_or_compute(mesh), dtype=np.float32)).astype(np.float16)
            sets.append(FaceSet(name, item.source, item.jaw, f, labels, mesh.face_areas.copy(),
                                mesh.face_centroids[:, 0].astype(np.float32)))
    return sets


def _fit_normalizer(root: DataFolders, cache: FeatureCache, seed: int, sources: Sequence[str] | None) -> FeatureNormalizer:
    rng = np.random.default_rng([seed, 104729])
    parts = []
    for _, mesh in _canonical_items(root, "train", sources):
        f = np.asarray(cache.get_or_compute(mesh), dtype=np.float32)
        parts.append(f[rng.choice(len(f), size=min(NORMALIZER_FACES, len(f)), replace=False)])
    return fit_normalizer(parts)


def git_commit() -> str | None:
    """HEAD of the checkout toothseg runs from (None outside git), for provenance records."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=10)
    except OSError:
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def _fingerprint(mesh: Mesh) -> tuple:
    """Faces, area and area-weighted centroid, rounded: the same scan read from another file."""
    a = mesh.face_areas
    c = (mesh.face_centroids * a[:, None]).sum(axis=0) / max(a.sum(), 1e-12)
    return (mesh.n_faces, round(float(a.sum()), 1), *np.round(c, 2).tolist())


def _refuse_held_out_copies(root: list[Path]) -> None:
    """An :class:`~toothseg.errors.InputError` when a reviewed train scan is a copy of a shared val or
    test scan (a user who segmented and reviewed those would train on what selects and scores the model)."""
    reviewed = SharedDataset(root, source=REVIEWED)
    if not reviewed.entries:
        return
    held = {_fingerprint(it.mesh): it.name for it in SharedDataset(root, split=["val", "test"])}
    for i, item in enumerate(reviewed):
        if (name := held.get(_fingerprint(item.mesh))) is not None:
            raise InputError(f"{reviewed.path(i)}: a reviewed copy of the val/test scan {name}; training on it would "
                             "leak it into model selection and scoring (remove its reviewed mark or the folder)")


def prepare(
    data: DataFolders, cache_dir: str | Path | None = None, seed: int = 0,
    normalizer: FeatureNormalizer | None = None, progress: bool = True, sources: Sequence[str] | None = None,
    augment: Sequence[str] = (),
) -> tuple[FeatureNormalizer, list[FaceSet], list[FaceSet]]:
    """The normaliser (fitted on the train split's scans unless given) and the train and val sets, of
    ``sources`` only (None: every source), the train scans with their ``augment`` variants; an
    :class:`~toothseg.errors.InputError` when the data folders have no train or no val scans (of those
    sources) or ``augment`` names an unknown transform."""
    root = [Path(data)] if isinstance(data, (str, Path)) else [Path(d) for d in data]
    lists = ", ".join(str(r / ("manifest.csv" if (r / "manifest.csv").is_file() else "summary.csv")) for r in root)
    of = f" of source {', '.join(sources)}" if sources is not None else ""
    for split in ("train", "val"):
        if not SharedDataset(root, split=split, source=sources).entries:
            raise InputError(f"{lists}: no scans{of} in the {split} split (training needs train scans and val scans)")
    _refuse_held_out_copies(root)
    unknown = sorted(set(augment) - set(MESH_AUGMENTATIONS))
    if unknown:
        raise InputError(f"unknown mesh augmentation {', '.join(unknown)} (known: {', '.join(MESH_AUGMENTATIONS)})")
    cache = FeatureCache(cache_dir if cache_dir is not None else default_cache_dir())
    if normalizer is None:
        normalizer = _fit_normalizer(root, cache, seed, sources)
    train = load_sets(root, "train", cache, normalizer, progress, sources, augment, seed)
    val = load_sets(root, "val", cache, normalizer, progress, sources)
    return normalizer, train, val


def train_variant(
    data: DataFolders,
    out: str | Path,
    variant: str = "two-level",
    cache_dir: str | Path | None = None,
    epochs: int | None = None,
    faces_per_scan: int = FACES_PER_SCAN,
    resume: bool = False,
    seed: int = 0,
    log: Callable[[str], None] = print,
    progress: bool = True,
    command: str | None = None,
    prepared: tuple[FeatureNormalizer, list[FaceSet], list[FaceSet]] | None = None,
    eval_faces: int | None = EVAL_FACES,
    sources: Sequence[str] | None = None,
    augment: Sequence[str] = (),
    feature_augment: bool = True,
    drop_blocks: Sequence[str] = (),
) -> NetBundle:
    """Train ``variant`` on the train split of ``data`` (one or more data folders: shared data,
    reviewed folders), select on its val split,
    write the model directory ``out`` (with checkpoints, resumable) and return the model.
    ``epochs`` overrides the per-task defaults (:data:`EPOCHS`); ``command`` (the command line
    that ran this) goes into ``meta.json``; ``prepared`` reuses the output of :func:`prepare`;
    ``eval_faces`` faces per val scan for the final accuracy (None: all); ``sources`` the
    manifest sources trained and selected on (None: all; the source-transfer protocol leaves one out);
    ``augment`` the mesh-level variants added to every train scan (:data:`.meshaug.MESH_AUGMENTATIONS`);
    ``feature_augment`` False trains without :class:`.augment.FeatureAugmenter` (the ablation);
    ``drop_blocks`` the feature blocks the face networks go without (:data:`toothseg.features.BLOCKS`;
    COORD, the face's position, is the paper's own ablation, Table 3, and the Guo variants'
    default), which segmenting with the model then does not compute."""
    v = VARIANTS[variant]
    dropped = {*drop_blocks, *(() if v.use_coord else ("COORD",))}
    try:
        ignore = block_ranges(dropped)
    except ValueError as e:
        raise InputError(str(e)) from None
    if len(dropped) == len(BLOCKS):
        raise InputError("--drop-blocks: every feature block dropped; the networks would read nothing")
    v = replace(v, use_coord="COORD" not in dropped)
    out = Path(out)
    entries = SharedDataset(data, split=("train", "val"), source=sources).entries
    scans = sorted(f"{e.split}:{e.source}:{e.file}" for e in entries) + [f"augment:{a}" for a in augment] \
        + ([] if feature_augment else ["no-feature-augment"]) + [f"no-{b.lower()}" for b, _ in BLOCKS if b in dropped]
    data_id = hashlib.sha1("\n".join(scans).encode()).hexdigest()[:16]  # resume only on the same scans

    def trainer(task: str, features_augment: FeatureAugmenter | None = None) -> Trainer:
        return Trainer(
            task=task, arch=v.arch, epochs=epochs or EPOCHS[task], faces_per_scan=faces_per_scan,
            balanced=v.balanced, class_weighted=v.class_weighted, ignore=ignore,
            augment=features_augment, seed=seed, data_id=data_id, checkpoint=out / f"checkpoint_{task}.pt", resume=resume,
            log=log, progress=progress,
        )

    for task in v.tasks:  # a checkpoint of other parameters fails now, not after the features are loaded
        trainer(task).load_checkpoint()
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    norm_file = out / "normalizer.npz"
    if prepared is None:
        given = FeatureNormalizer.load(norm_file) if resume and norm_file.is_file() else None
        prepared = prepare(data, cache_dir, seed, given, progress, sources, augment)
        log(f"{variant}: {len(prepared[1])} train scans, {len(prepared[2])} val scans, features loaded in "
            f"{time.perf_counter() - t_start:.0f}s")
    normalizer, train, val = prepared
    normalizer.save(norm_file)

    features_augment = FeatureAugmenter(normalizer) if feature_augment else None
    nets, training = {}, {}
    for task in v.tasks:
        fitted = trainer(task, features_augment).fit(train, val)
        nets[task] = fitted.net_
        training[task] = {"best_epoch": fitted.best_epoch_, "val_sample_area_acc": fitted.best_val_,
                          "train_seconds": fitted.train_seconds_, "history": fitted.history_}

    bundle = NetBundle(variant, nets, normalizer)
    rows = evaluate_sets(bundle, val, max_faces=eval_faces, seed=seed)
    bundle.meta = {
        "training_command": command,
        "git_commit": git_commit(), "seed": seed, "torch": torch.__version__, "threads": torch.get_num_threads(),
        "train_scans": len(train) // (1 + len(augment)), "mesh_augment": list(augment), "feature_augment": feature_augment,
        "use_coord": v.use_coord, "blocks": [b for b, _ in BLOCKS if b not in dropped],
        "val_scans": len(val), "faces_per_scan": faces_per_scan,
        "sources": sorted({s.source for s in train}),
        "training": training, "total_seconds": time.perf_counter() - t_start,
        "val_eval_faces_per_scan": eval_faces,
        "val": summarize(rows),
        "network_seconds_per_16k_faces": 16000 * float(np.mean([r["seconds_per_face"] for r in rows])),
    }
    save_model(bundle, out)
    for src, m in bundle.meta["val"].items():
        log(f"val {src:12s} ({m['scans']} scans): teeth {m['teeth']:.4f}  type {m['type']:.4f}  fdi {m['fdi']:.4f}")
    return bundle
