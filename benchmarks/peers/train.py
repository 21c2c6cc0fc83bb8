"""Train a peer network on the shared scans' cells, and segment meshes with a trained one (issue #14).

One loop for every model module (``meshsegnet``, ``dgcnn``) with the interface of the contract::

    NAME: str
    build(n_classes=17, **params) -> torch.nn.Module     # forward(batch) -> (B, C, N) logits
    batch_of(cells, idx) -> dict[str, torch.Tensor]       # idx None: all cells of each scan
    loss(logits, target) -> torch.Tensor                  # target (B, N) int64 classes
    postprocess(cells, probs) -> (N,) classes             # probs (N, C)
    TRAINING: dict (optional)                             # lr, batch_size, n_cells, epochs, weight_decay, amsgrad, lr_step

Run (from the repository root)::

    python benchmarks/peers/train.py --model meshsegnet --out DIR --epochs N [--sources S ...]
        [--rotate] [--seed 0] [--threads 2] [--limit N] [--data ROOT] [--param key=value ...] [--resume]

Every epoch: each train scan once, as ``n_cells`` sampled cells (:func:`cells.sample_cells`), in
batches of ``batch_size`` scans, Adam; then the val scans on all their cells (argmax, no
post-processing), scored by area-weighted cell accuracy (mean over scans). The best epoch's weights
are ``DIR/model.pt``; ``DIR/curves.json`` has one row per epoch, ``DIR/meta.json`` the run.
:func:`load` gives a :class:`PeerSegmenter` whose :meth:`~PeerSegmenter.segment` labels any mesh.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import shlex  # noqa: E402
import time  # noqa: E402
from types import ModuleType  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from cells import PREP_VERSION, N_CLASSES, Cells, class_to_fdi, prepare, prepare_dataset, random_rotation, sample_cells  # noqa: E402
from toothseg.fdi import Jaw  # noqa: E402
from toothseg.mesh import Mesh  # noqa: E402
from toothseg.simplify import backproject  # noqa: E402

__all__ = ["DEFAULT_TRAINING", "model_module", "optimizer_step", "train", "evaluate_cells", "cell_accuracy", "load", "PeerSegmenter"]

DEFAULT_TRAINING = {"lr": 1e-3, "batch_size": 10, "n_cells": 6000, "epochs": 200, "weight_decay": 0.0, "amsgrad": False, "lr_step": None}
"""Used where a model module's ``TRAINING`` says nothing. ``lr_step``: (epochs, factor) of a step
schedule, or None."""


def model_module(name: str) -> ModuleType:
    """The model module ``benchmarks/peers/NAME.py``."""
    return importlib.import_module(name)


def training_params(mod: ModuleType) -> dict:
    return DEFAULT_TRAINING | dict(getattr(mod, "TRAINING", {}))


def cell_accuracy(cells: Cells, pred: np.ndarray) -> float:
    """Area-weighted share of cells whose class is right."""
    return float(np.sum(cells.areas * (pred == cells.labels)) / max(cells.areas.sum(), 1e-12))


def predict_probs(mod: ModuleType, model: torch.nn.Module, cells: Cells) -> np.ndarray:
    """(N, C) softmax of the model on all cells of one scan (eval mode, no gradients)."""
    model.eval()
    with torch.no_grad():
        logits = model(mod.batch_of([cells], None))
    return torch.softmax(logits[0].float(), dim=0).T.cpu().numpy()


def evaluate_cells(mod: ModuleType, model: torch.nn.Module, scans: list[Cells]) -> float:
    """Mean over ``scans`` of the area-weighted cell accuracy of the argmax (model selection)."""
    if not scans:
        return float("nan")
    return float(np.mean([cell_accuracy(c, predict_probs(mod, model, c).argmax(axis=1)) for c in scans]))


def optimizer_step(mod: ModuleType, model: torch.nn.Module, opt: torch.optim.Optimizer,
                   batch: dict[str, torch.Tensor], target: torch.Tensor) -> float:
    """One step of ``opt`` on the module's loss of ``model(batch)`` against ``target``; the loss before it."""
    opt.zero_grad()
    loss = mod.loss(model(batch), target)
    loss.backward()
    opt.step()
    return float(loss.detach())


def train(
    model_name: str, out: Path, epochs: int | None = None, sources: list[str] | None = None, rotate: bool = False,
    seed: int = 0, threads: int = 2, limit: int | None = None, root: Path | None = None,
    params: dict | None = None, train_cells: list[Cells] | None = None, val_cells: list[Cells] | None = None,
    command: str | None = None, overrides: dict | None = None, resume: bool = False,
) -> dict:
    """Train ``model_name`` and write ``out``/model.pt, curves.json, meta.json; returns meta.

    ``train_cells``/``val_cells`` replace the shared scans (tests: synthetic arches).
    ``overrides`` replace entries of the module's ``TRAINING`` (lr, batch_size, n_cells, ...).
    ``resume``: continue from ``out``/checkpoint.pt (written after every epoch: weights, optimiser,
    schedule, random states, curves) up to ``epochs``; a checkpoint of another run (model, parameters,
    training, sources, rotation, seed) is refused with a ValueError.
    """
    from rich.console import Console
    from rich.progress import Progress

    console = Console(stderr=True)
    torch.set_num_threads(max(1, threads))
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    mod = model_module(model_name)
    tp = training_params(mod) | (overrides or {})
    epochs = int(tp["epochs"] if epochs is None else epochs)
    params = dict(params or {})
    if train_cells is None:
        train_cells = prepare_dataset("train", sources, root, limit=limit)
    if val_cells is None:
        val_cells = prepare_dataset("val", sources, root, limit=limit)
    model = mod.build(N_CLASSES, **params)
    opt = torch.optim.Adam(model.parameters(), lr=tp["lr"], weight_decay=tp["weight_decay"],
                           amsgrad=bool(tp["amsgrad"]))
    sched = None if not tp["lr_step"] else torch.optim.lr_scheduler.StepLR(opt, int(tp["lr_step"][0]), float(tp["lr_step"][1]))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "model": mod.NAME, "module": model_name, "params": params, "training": tp, "rotate": rotate, "seed": seed,
        "threads": threads, "command": command, "sources": sources, "epochs": epochs,
        "n_train": len(train_cells), "n_val": len(val_cells), "prep_version": PREP_VERSION,
        "n_parameters": int(sum(p.numel() for p in model.parameters())),
        "best_epoch": None, "val_accuracy": None, "seconds": 0.0,
    }
    curves: list[dict] = []
    best = -1.0
    ckpt = out / "checkpoint.pt"
    same = ("model", "params", "training", "rotate", "seed", "sources", "n_train", "n_val", "prep_version")
    if resume and ckpt.is_file():
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        differ = [k for k in same if state["meta"][k] != meta[k]]
        if differ:
            raise ValueError(f"{ckpt}: written by another run ({', '.join(differ)} differ)")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        if sched is not None:
            sched.load_state_dict(state["scheduler"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        curves, best = state["curves"], state["best"]
        meta |= {k: state["meta"][k] for k in ("best_epoch", "val_accuracy")} | {"resumed_after_epoch": len(curves)}
    t_start = time.perf_counter() - sum(r["seconds"] for r in curves)  # seconds of the epochs already done
    bs, n_cells = int(tp["batch_size"]), int(tp["n_cells"])
    n_batches = max(1, (len(train_cells) + bs - 1) // bs)
    if n_batches > 1 and len(train_cells) % bs == 1:
        n_batches -= 1  # a last batch of one scan joins the one before (batch norm over scans needs two)
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("training", total=epochs * n_batches, completed=len(curves) * n_batches)
        for epoch in range(len(curves) + 1, epochs + 1):
            t0 = time.perf_counter()
            model.train()
            order = rng.permutation(len(train_cells))
            losses = []
            for b in range(n_batches):
                group = [train_cells[i] for i in order[b * bs:(b + 1) * bs if b < n_batches - 1 else None]]
                if rotate:
                    group = [c.rotated(random_rotation(rng)) for c in group]
                idx = [sample_cells(c, n_cells, rng) for c in group]
                target = torch.from_numpy(np.stack([c.labels[i] for c, i in zip(group, idx)])).long()
                losses.append(optimizer_step(mod, model, opt, mod.batch_of(group, idx), target))
                progress.update(task, advance=1, description=f"epoch {epoch}/{epochs} loss {np.mean(losses):.4f}")
            if sched is not None:
                sched.step()
            acc = evaluate_cells(mod, model, val_cells)
            secs = time.perf_counter() - t0
            curves.append({"epoch": epoch, "loss": float(np.mean(losses)), "val_accuracy": acc, "seconds": secs})
            if epoch == 1 or acc > best:
                best = acc
                torch.save(model.state_dict(), out / "model.pt")
                meta["best_epoch"], meta["val_accuracy"] = epoch, acc
            meta["seconds"] = time.perf_counter() - t_start
            meta["epochs_done"] = epoch
            torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(),
                        "scheduler": None if sched is None else sched.state_dict(), "rng": rng.bit_generator.state,
                        "torch_rng": torch.get_rng_state(), "curves": curves, "best": best, "meta": meta}, ckpt)
            (out / "curves.json").write_text(json.dumps(curves, indent=1))
            (out / "meta.json").write_text(json.dumps(meta, indent=1))
            progress.console.print(f"epoch {epoch:4d}  loss {curves[-1]['loss']:.4f}  val acc {acc:.4f}  {secs:.1f} s")
    return meta


# --- inference -----------------------------------------------------------------------------------

class PeerSegmenter:
    """A trained peer network: :meth:`segment` labels a mesh's faces with FDI numbers."""

    def __init__(self, module: ModuleType, model: torch.nn.Module, meta: dict) -> None:
        self.module, self.model, self.meta = module, model, meta
        self.timings: dict[str, float] = {}

    def segment(self, mesh: Mesh, jaw: str | None = "auto") -> tuple[np.ndarray, Jaw]:
        """(F,) FDI labels of ``mesh``'s faces in input order, and the jaw (detected unless given):
        cells → forward on all cells → softmax → the paper's post-processing → FDI → nearest cell.
        A model trained with random rotations (``meta["rotate"]``) sees the scan in its own
        coordinates, as its paper's; the others in toothseg's canonical frame."""
        t = time.perf_counter()
        cells = prepare(mesh, None, jaw, frame=not self.meta.get("rotate", False))
        t1 = time.perf_counter()
        probs = predict_probs(self.module, self.model, cells)
        t2 = time.perf_counter()
        cls = np.asarray(self.module.postprocess(cells, probs), dtype=np.int64)
        t3 = time.perf_counter()
        full = mesh.transformed(cells.matrix)
        labels = backproject(cells.mesh, full, class_to_fdi(cls, cells.jaw))
        t4 = time.perf_counter()
        self.timings = {"prepare": t1 - t, "forward": t2 - t1, "postprocess": t3 - t2, "backproject": t4 - t3}
        return labels, cells.jaw


def load(directory: str | Path) -> PeerSegmenter:
    """The :class:`PeerSegmenter` of a :func:`train` output folder (its best weights)."""
    d = Path(directory)
    meta = json.loads((d / "meta.json").read_text())
    mod = model_module(meta["module"])
    model = mod.build(N_CLASSES, **meta["params"])
    model.load_state_dict(torch.load(d / "model.pt", map_location="cpu", weights_only=True))
    model.eval()
    return PeerSegmenter(mod, model, meta)


def _param(s: str) -> tuple[str, object]:
    k, _, v = s.partition("=")
    try:
        return k, json.loads(v)
    except json.JSONDecodeError:
        return k, v


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="model module in benchmarks/peers (meshsegnet, dgcnn)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--epochs", type=int, default=None, help="default: the module's TRAINING['epochs']")
    ap.add_argument("--sources", nargs="*", default=None)
    ap.add_argument("--rotate", action="store_true", help="random rotation of every sample (the papers' augmentation)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="first N train and N val scans (smoke runs)")
    ap.add_argument("--data", type=Path, default=None, help="shared data folder (default: find_shared_data)")
    ap.add_argument("--param", type=_param, action="append", default=[], help="build() parameter key=value")
    ap.add_argument("--train", type=_param, action="append", default=[], help="TRAINING override key=value (lr, batch_size, n_cells)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt up to --epochs")
    a = ap.parse_args(argv)
    cmd = " ".join(shlex.quote(x) for x in [sys.executable, *sys.argv])
    meta = train(a.model, a.out, a.epochs, a.sources, a.rotate, a.seed, a.threads, a.limit, a.data,
                 dict(a.param), command=cmd, overrides=dict(a.train), resume=a.resume)
    print(json.dumps({k: meta[k] for k in ("model", "best_epoch", "val_accuracy", "seconds")}))


if __name__ == "__main__":
    main()
