"""Training of one face classifier (Sec. 4.3) from cached, normalised features.

:class:`Trainer` is estimator-like: ``__init__`` stores the parameters, :meth:`Trainer.fit`
learns from lists of :class:`FaceSet` (one per scan) and keeps the network with the best
area-weighted accuracy (Eq. 12) on a fixed sample of the validation faces (early stopping).
An epoch draws ``faces_per_scan`` faces from every training scan, class-balanced within the scan
(or uniformly, for the one-level variants of Table 3), augments them (:mod:`.augment`) and runs
one pass of Adam over them. Every random step is seeded from ``(seed, epoch)``, and a checkpoint
written after each epoch lets an interrupted run resume where it stopped with the same result.
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import InputError, reading
from ..fdi import Jaw
from ..labels import area_accuracy
from .models import Ignore, build_net, class_probabilities
from .tasks import TASKS

__all__ = ["FaceSet", "Trainer"]


@dataclass(frozen=True)
class FaceSet:
    """One labelled scan as the networks see it.

    ``feats`` (F, 600) normalised features (float16 or float32), ``labels`` (F,) FDI labels,
    ``areas`` (F,) face areas (mm²) for Eq. 12, ``x`` (F,) canonical x of the face centroids
    (patient's left > 0), ``source`` the dataset it comes from.
    """

    name: str
    source: str
    jaw: Jaw
    feats: np.ndarray
    labels: np.ndarray
    areas: np.ndarray
    x: np.ndarray


Augment = Callable[[np.ndarray, np.ndarray, np.random.Generator], tuple[np.ndarray, np.ndarray]]


class Trainer:
    """Trains one network for one task (``teeth``, ``type`` or ``fdi17``, see :mod:`.tasks`).

    Parameters: ``arch`` "cnn" (Table 1) or "mlp"; ``epochs`` maximum number of epochs;
    ``faces_per_scan`` faces drawn from each training scan per epoch; ``balanced`` draws them
    equally from every class present in the scan (else uniformly); ``class_weighted`` weights the
    cross-entropy by inverse class frequency over the training faces (WLF of Table 3);
    ``ignore`` feature column ranges the network zeroes; ``augment`` a callable
    ``(feats, labels, rng) -> (feats, labels)`` applied to each epoch's draw; ``patience``
    epochs without a better validation accuracy before stopping; ``lr`` and ``lr_decay``
    (per epoch) of Adam; ``val_faces_per_scan`` size of the fixed validation sample per scan;
    ``data_id`` names the training data (the recipe: a hash of the train and val scans), so
    that a checkpoint is resumed only on the data it was trained on;
    ``checkpoint`` file written after every epoch, read back when ``resume``; ``log`` receives
    one line per epoch; ``progress`` shows a rich progress bar.

    After :meth:`fit`: ``net_`` (best network, eval mode), ``best_epoch_``, ``best_val_``,
    ``history_`` (one dict per epoch), ``train_seconds_``.
    """

    def __init__(
        self,
        task: str = "teeth",
        arch: str = "cnn",
        epochs: int = 6,
        faces_per_scan: int = 2000,
        balanced: bool = True,
        class_weighted: bool = False,
        ignore: Ignore = (),
        augment: Augment | None = None,
        batch_size: int = 256,
        lr: float = 1e-3,
        lr_decay: float = 0.8,
        patience: int = 2,
        val_faces_per_scan: int = 2000,
        seed: int = 0,
        data_id: str = "",
        checkpoint: str | Path | None = None,
        resume: bool = False,
        log: Callable[[str], None] | None = print,
        progress: bool = True,
    ) -> None:
        self.task, self.arch, self.epochs, self.faces_per_scan = task, arch, epochs, faces_per_scan
        self.balanced, self.class_weighted, self.augment = balanced, class_weighted, augment
        self.ignore: Ignore = tuple((int(a), int(b)) for a, b in ignore)
        self.batch_size, self.lr, self.lr_decay, self.patience = batch_size, lr, lr_decay, patience
        self.val_faces_per_scan, self.seed, self.data_id = val_faces_per_scan, seed, data_id
        self.checkpoint, self.resume, self.log, self.progress = checkpoint, resume, log, progress

    # ----------------------------------------------------------------------------- sampling
    def _draw(self, labels: np.ndarray, rng: np.random.Generator, k: int, balanced: bool) -> np.ndarray:
        """Indices of ``k`` faces of one scan that take part in the task (with replacement only
        where a class has fewer faces than its share)."""
        task = TASKS[self.task]
        idx = np.flatnonzero(task.mask(labels))
        if len(idx) == 0:
            return idx
        if not balanced:
            return rng.choice(idx, size=k, replace=len(idx) < k)
        y = task.targets(labels[idx])
        classes = np.unique(y)
        share = -(-k // len(classes))
        parts = []
        for c in classes:  # a class repeats at most 3 times over, so a sliver of a tooth stays a sliver
            members = idx[y == c]
            n = min(share, 3 * len(members))
            parts.append(rng.choice(members, size=n, replace=len(members) < n))
        return np.concatenate(parts)

    def _epoch_data(self, sets: Sequence[FaceSet], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        feats, labels = [], []
        for s in sets:
            i = np.sort(self._draw(s.labels, rng, self.faces_per_scan, self.balanced))
            feats.append(np.asarray(s.feats[i], dtype=np.float32))
            labels.append(s.labels[i])
        x, lab = np.concatenate(feats), np.concatenate(labels)
        if self.augment is not None:
            x, lab = self.augment(x, lab, rng)
        return x, lab

    def _val_sample(self, sets: Sequence[FaceSet]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng([self.seed, 7919])
        task = TASKS[self.task]
        feats, targets, areas = [], [], []
        for s in sets:
            i = np.unique(self._draw(s.labels, rng, self.val_faces_per_scan, balanced=False))
            feats.append(np.asarray(s.feats[i], dtype=np.float32))
            targets.append(task.targets(s.labels[i]))
            areas.append(s.areas[i])
        return np.concatenate(feats), np.concatenate(targets), np.concatenate(areas)

    def _class_weights(self, sets: Sequence[FaceSet]) -> torch.Tensor | None:
        if not self.class_weighted:
            return None
        task = TASKS[self.task]
        counts = np.zeros(task.n_classes)
        for s in sets:
            counts += np.bincount(task.targets(s.labels[task.mask(s.labels)]), minlength=task.n_classes)
        w = np.where(counts > 0, counts.sum() / (task.n_classes * np.maximum(counts, 1)), 0.0)
        return torch.tensor(w, dtype=torch.float32)

    # ----------------------------------------------------------------------------- checkpoints
    def _config(self) -> dict:
        return {k: getattr(self, k) for k in (
            "task", "arch", "epochs", "faces_per_scan", "balanced", "class_weighted", "ignore",
            "batch_size", "lr", "lr_decay", "patience", "val_faces_per_scan", "seed", "data_id")}

    def _save(self, state: dict) -> None:
        if self.checkpoint is None:
            return
        path = Path(self.checkpoint)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save(state, tmp)
        os.replace(tmp, path)

    def load_checkpoint(self) -> dict | None:
        """The checkpoint's state when resuming from one (else None); an :class:`InputError` when
        it is unreadable or was written with other parameters (``epochs`` may differ)."""
        if not (self.resume and self.checkpoint is not None and Path(self.checkpoint).is_file()):
            return None
        with reading(self.checkpoint):
            state = torch.load(self.checkpoint, weights_only=False)
            theirs = dict(state["config"])
        other = {k: (theirs.get(k), v) for k, v in self._config().items() if k != "epochs" and theirs.get(k) != v}
        if other:
            raise InputError(f"{self.checkpoint}: written with other parameters ("
                             + ", ".join(f"{k} {was!r}, now {now!r}" for k, (was, now) in other.items())
                             + "); resume with those, or train without --resume")
        return state

    # ----------------------------------------------------------------------------- training
    def fit(self, train: Sequence[FaceSet], val: Sequence[FaceSet]) -> Trainer:
        """Train on ``train``, select on ``val``; returns self."""
        task = TASKS[self.task]
        torch.manual_seed(self.seed)
        net = build_net(self.arch, task.n_classes, self.ignore)
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        loss_fn = nn.CrossEntropyLoss(weight=self._class_weights(train))
        vx, vy, va = self._val_sample(val)
        state = self.load_checkpoint() or {
            "config": self._config(), "epoch": 0, "best_val": -1.0, "best_epoch": 0, "bad": 0,
            "history": [], "best_net": None, "seconds": 0.0, "stopped": False,
        }
        if state["epoch"] > 0:
            net.load_state_dict(state["net"])
            opt.load_state_dict(state["opt"])
            self._say(f"{self.task}: resumed after epoch {state['epoch']}")

        while state["epoch"] < self.epochs and not state["stopped"]:
            epoch = state["epoch"]
            t0 = time.perf_counter()
            rng = np.random.default_rng([self.seed, epoch])
            torch.manual_seed(self.seed * 100003 + epoch)
            for g in opt.param_groups:
                g["lr"] = self.lr * self.lr_decay**epoch
            x, lab = self._epoch_data(train, rng)
            y = task.targets(lab)
            order = rng.permutation(len(y))
            loss_sum, n_seen = self._one_pass(net, opt, loss_fn, x, y, order, f"{self.task} epoch {epoch + 1}/{self.epochs}")
            val_acc = area_accuracy(class_probabilities(net, vx).argmax(1), vy, va)
            seconds = time.perf_counter() - t0
            state["seconds"] += seconds
            better = val_acc > state["best_val"]
            if better:
                state.update(best_val=val_acc, best_epoch=epoch + 1, bad=0, best_net=copy.deepcopy(net.state_dict()))
            else:
                state["bad"] += 1
            state["stopped"] = state["bad"] >= self.patience
            row = {"epoch": epoch + 1, "loss": loss_sum / max(n_seen, 1), "val_area_acc": val_acc,
                   "lr": opt.param_groups[0]["lr"], "samples": int(n_seen), "seconds": seconds}
            state["history"].append(row)
            state.update(epoch=epoch + 1, net=net.state_dict(), opt=opt.state_dict())
            self._save(state)
            self._say(
                f"{self.task} epoch {epoch + 1}/{self.epochs}: loss {row['loss']:.4f}  val area acc "
                f"{val_acc:.4f}{' *' if better else ''}  lr {row['lr']:.2e}  {n_seen} samples  "
                f"{seconds:.0f}s ({n_seen / seconds:.0f}/s)"
            )
            if state["stopped"]:
                self._say(f"{self.task}: early stop, best epoch {state['best_epoch']}")

        if state["best_net"] is not None:
            net.load_state_dict(state["best_net"])
        self.net_ = net.eval()
        self.best_epoch_, self.best_val_ = state["best_epoch"], state["best_val"]
        self.history_, self.train_seconds_ = state["history"], state["seconds"]
        return self

    def _one_pass(
        self, net: nn.Module, opt: torch.optim.Optimizer, loss_fn: nn.Module, x: np.ndarray, y: np.ndarray,
        order: np.ndarray, title: str,
    ) -> tuple[float, int]:
        """One pass of minibatch Adam over ``x[order]``; returns (summed loss, samples)."""
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        net.train()
        starts = range(0, len(order), self.batch_size)
        loss_sum, n_seen = 0.0, 0
        with Progress(
            "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
            TimeRemainingColumn(), transient=True, disable=not self.progress,
        ) as bar:
            job = bar.add_task(title, total=len(order))
            for s in starts:
                b = order[s : s + self.batch_size]
                xb, yb = torch.from_numpy(x[b]), torch.from_numpy(y[b])
                opt.zero_grad(set_to_none=True)
                loss = loss_fn(net(xb), yb)
                loss.backward()
                opt.step()
                loss_sum += loss.item() * len(b)
                n_seen += len(b)
                bar.advance(job, len(b))
        return loss_sum, n_seen

    def _say(self, line: str) -> None:
        if self.log is not None:
            self.log(line)
