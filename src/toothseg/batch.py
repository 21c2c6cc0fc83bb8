"""Many scans at once: folders expanded, jobs run in-process, in a process pool or on a Dask
cluster, one progress bar, a summary CSV and resume.

Each job is :func:`toothseg.pipeline.segment_file` on one scan. A worker process builds its
:class:`~toothseg.pipeline.Segmenter` (and loads the model) once, on its first job, and keeps it.
Pool workers run torch and numba on ``cores // workers`` threads so the workers do not
oversubscribe the machine; Dask workers on ``cores // worker threads``.

Resume. With a summary (``OUT/summary.csv``, :data:`SUMMARY`), a scan is skipped when its row
says ``ok`` (or ``skipped``), the input's size and modification time and the settings (jaw,
model, segment_file options) are those of that row, and every output file the row lists
exists; a scan whose row says ``reviewed`` (corrected in ``toothseg review``) is skipped whenever
its outputs exist, whatever the input and settings, so that a person's correction is never
overwritten (delete its outputs to segment it again). This is safe because ``segment_file`` writes a scan's outputs all or none, each
atomically, and the row is written only after them: a crash between the two leaves outputs
without a row, and the scan is redone. The summary itself is rewritten atomically (at most
every :data:`SAVE_EVERY_S` seconds during a run, and when it ends, also on Ctrl-C or an
error), so a crash loses at most the rows of the last seconds, which are then redone. Failed
scans are always retried.

Dask: the input and output paths are sent as absolute paths, so the workers must see the same
filesystem (and have toothseg installed); the scheduler is given as an address.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import inspect
import multiprocessing
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

from .errors import InputError
from .io import READ_FORMATS, atomic_path, write_text_atomic
from .pipeline import Segmenter, segment_file
from .threads import limit_threads, threads_per_worker, worker_environment

__all__ = ["SUMMARY", "TEETH_CSV", "BOLTON_CSV", "SAVE_EVERY_S", "COLUMNS", "Row", "find_scans", "run_batch",
           "read_summary", "write_summary", "write_measurement_tables"]

SUMMARY = "summary.csv"
"""File name of the summary in the output folder."""

TEETH_CSV = "teeth.csv"
"""One row per tooth of every scan of a run (:func:`write_measurement_tables`)."""

BOLTON_CSV = "bolton.csv"
"""One row per patient with both jaws in a run: Bolton's ratios (:func:`toothseg.measure.bolton`)."""

SAVE_EVERY_S = 2.0
"""Least seconds between two rewrites of the summary during a run."""

COLUMNS = ("file", "status", "jaw", "teeth", "n_teeth", "confidence", "needs_review", "reviewed", "seconds", "warnings",
           "error", "outputs", "input_stamp", "settings")
"""Summary columns. ``teeth`` FDI numbers separated by spaces; ``confidence`` the probability of
the scan's numbering and ``needs_review`` (``yes``/``no``) whether the review model flags it
(:class:`toothseg.doubt.ReviewModel`); ``reviewed`` (``yes``/``no``) whether a person
has corrected and saved the outputs (``toothseg review``, :mod:`toothseg.review.store`; a scan
segmented again is ``no`` again); ``warnings`` (the input repairs)
and ``outputs`` (file names relative to the output folder) separated by ``"; "``;
``input_stamp`` the input's size and modification time; ``settings`` jaw, model and the
segment_file options that are not at their defaults."""

_SEP = "; "
_DONE = ("ok", "skipped")


@dataclass(frozen=True)
class Row:
    """One scan's result. ``status`` is ``ok``, ``error`` or ``skipped`` (finished by an earlier
    run, not redone: the other fields are that run's). ``path`` is the input as given (absolute
    in the summary's ``file`` column). ``traceback`` is that of an unexpected error (not of an
    :class:`InputError`; not in the summary)."""

    path: Path
    status: str
    jaw: str = ""
    teeth: tuple[int, ...] = ()
    confidence: float | None = None
    needs_review: bool = False
    reviewed: bool = False
    seconds: float = 0.0
    warnings: tuple[str, ...] = ()
    error: str = ""
    outputs: tuple[str, ...] = ()
    input_stamp: str = ""
    settings: str = ""
    traceback: str = ""

    def to_csv(self) -> dict[str, str]:
        """The summary row."""
        return {
            "file": str(self.path.resolve()), "status": self.status, "jaw": self.jaw,
            "teeth": " ".join(map(str, self.teeth)), "n_teeth": str(len(self.teeth)),
            "confidence": "" if self.confidence is None else f"{self.confidence:.4f}",
            "needs_review": ("yes" if self.needs_review else "no") if self.status in _DONE else "",
            "reviewed": ("yes" if self.reviewed else "no") if self.status in _DONE else "",
            "seconds": f"{self.seconds:.2f}", "warnings": _SEP.join(self.warnings), "error": self.error,
            "outputs": _SEP.join(self.outputs), "input_stamp": self.input_stamp, "settings": self.settings,
        }

    @classmethod
    def from_csv(cls, rec: dict[str, str]) -> Row:
        """A row read back from the summary; fields it lacks stay empty (the scan is then redone)."""
        def items(key: str) -> tuple[str, ...]:
            return tuple(s for s in (rec.get(key) or "").split(_SEP) if s)

        try:
            teeth = tuple(int(t) for t in (rec.get("teeth") or "").split())
            seconds = float(rec.get("seconds") or 0.0)
            confidence = float(rec["confidence"]) if rec.get("confidence") else None
        except ValueError:
            teeth, seconds, confidence = (), 0.0, None
        return cls(Path(rec.get("file") or ""), rec.get("status") or "", rec.get("jaw") or "", teeth, confidence,
                   rec.get("needs_review") == "yes", rec.get("reviewed") == "yes", seconds, items("warnings"),
                   rec.get("error") or "", items("outputs"), rec.get("input_stamp") or "", rec.get("settings") or "")


@dataclass(frozen=True)
class _Job:
    """What a worker needs for one scan (picklable). ``out`` is the output folder of the run,
    ``sub`` the scan's sub-folder in it; ``threads`` None leaves the process's thread counts."""

    path: str
    out: str
    sub: str
    jaw: str
    model: str | None
    options: tuple[tuple[str, object], ...]
    threads: int | None
    stamp: str
    settings: str


def write_measurement_tables(out: str | Path, docs: list[dict], index: bool = False) -> list[Path]:
    """Write ``OUT/teeth.csv`` (a row per tooth: scan, jaw, FDI and its measurements) and ``OUT/bolton.csv``
    (a row per patient with both jaws: :func:`toothseg.measure.bolton` of their widths) from the scans'
    JSON documents ``docs`` (each with ``file`` (its output path relative to OUT, without suffix), ``jaw``,
    ``id_patient`` and ``measurements``); with ``index``, also ``OUT/index.html``
    (:func:`toothseg.report.index_html`, each doc's ``report`` page linked). Returns the files written."""
    from .measure import bolton_by_patient

    out = Path(out)
    lengths = ("mesiodistal_mm", "buccolingual_mm", "crown_height_mm", "crown_area_mm2")
    teeth = [{"scan": d["file"], "jaw": d["jaw"], "fdi": fdi} | {k: m[k] for k in lengths}
             for d in docs for fdi, m in d["measurements"]["teeth"].items()]
    pairs = bolton_by_patient(docs)
    ratios = [{"patient": p, "ratio": name} | {k: b.get(k, "") for k in _BOLTON_COLUMNS[2:]}
              | {"missing": " ".join(map(str, b.get("missing", [])))} for p, r in pairs.items() for name, b in r.items()]
    written = [_write_csv(out / TEETH_CSV, ("scan", "jaw", "fdi", *lengths), teeth),
               _write_csv(out / BOLTON_CSV, _BOLTON_COLUMNS, ratios)]
    if index:
        from .report import INDEX, index_html

        entries = [{"stem": d["file"], "report": d["report"], "jaw": d["jaw"], "teeth": list(d["measurements"]["teeth"]),
                    "needs_review": d.get("needs_review", False),
                    "discrepancy_mm": d["measurements"]["arch"]["discrepancy_mm"]} for d in docs if d.get("report")]
        written.append(_write_if_changed(out / INDEX, index_html(entries, pairs)))
    return written


_BOLTON_COLUMNS = ("patient", "ratio", "ratio_percent", "norm_percent", "norm_sd", "upper_sum_mm", "lower_sum_mm",
                   "excess_in", "excess_mm", "missing")


def _write_csv(path: Path, columns: Sequence[str], rows: list[dict]) -> Path:
    """``rows`` under ``columns``, atomically; a file that already says so is left as it is."""
    import io

    text = io.StringIO(newline="")
    w = csv.DictWriter(text, columns)
    w.writeheader()
    w.writerows(rows)
    return _write_if_changed(path, text.getvalue())


def _write_if_changed(path: Path, text: str) -> Path:
    """``text`` to ``path`` atomically, unless the file holds it already (a resumed run changes nothing)."""
    if not (path.is_file() and path.read_bytes() == text.encode("utf-8")):
        write_text_atomic(path, text)
    return path


def _result_docs(out: Path, rows: Sequence[Row]) -> list[dict]:
    """The JSON documents of the scans done (``ok`` or ``skipped``) whose JSON holds measurements, with
    ``file`` and ``report`` (relative to ``out``) added."""
    import json

    from .report import REPORT_SUFFIX

    docs = []
    for row in rows:
        js = [o for o in row.outputs if o.endswith(".json")] if row.status in _DONE else []
        if not js or not (out / js[0]).is_file():
            continue
        doc = json.loads((out / js[0]).read_text(encoding="utf-8"))
        if "measurements" in doc:
            stem = js[0][:-len(".json")]
            report = f"{stem}{REPORT_SUFFIX}"
            docs.append(doc | {"file": stem, "report": report if report in row.outputs else None})
    return docs


def find_scans(folder: str | Path, recursive: bool = False) -> list[Path]:
    """Scan files (STL, OBJ, PLY, OFF, any case) in ``folder``, sorted; with ``recursive`` also
    in its sub-folders. Hidden files and folders (``.name``) are left out."""
    d = Path(folder)
    found = d.rglob("*") if recursive else d.iterdir()
    return sorted(p for p in found if p.suffix.lower() in READ_FORMATS and p.is_file()
                  and not any(part.startswith(".") for part in p.relative_to(d).parts))


def _expand(inputs: Sequence[str | Path], out: Path, recursive: bool) -> list[tuple[Path, str]]:
    """``(scan, output sub-folder)`` for every input: files as given, folders expanded (their
    sub-folders mirrored under ``out`` with ``recursive``)."""
    jobs: list[tuple[Path, str]] = []
    for given in map(Path, inputs):
        if not given.is_dir():
            jobs.append((given, ""))
            continue
        d = given.resolve()
        if out.resolve() == d or (recursive and d in out.resolve().parents):
            raise InputError(f"{given}: the output folder {out} is {'the input folder' if out.resolve() == d else 'inside it'}; "
                             "choose another")
        scans = find_scans(given, recursive)
        if not scans:
            raise InputError(f"{given}: no scans ({', '.join(e[1:].upper() for e in READ_FORMATS)}) in it")
        jobs += [(p, str(p.parent.relative_to(given))) for p in scans]
    first: dict[Path, int] = {}
    for i, (p, _) in enumerate(jobs):
        first.setdefault(p.resolve(), i)
    return [job for i, job in enumerate(jobs) if first[job[0].resolve()] == i]  # each file once


def _stamp(path: Path) -> str:
    try:
        st = path.stat()
    except OSError:
        return ""
    return f"{st.st_size}:{st.st_mtime_ns}"


def read_summary(path: str | Path) -> dict[str, Row]:
    """Rows of a summary CSV by absolute input path (empty when there is none)."""
    p = Path(path)
    if not p.is_file():
        return {}
    with open(p, newline="", encoding="utf-8") as fh:
        return {rec["file"]: Row.from_csv(rec) for rec in csv.DictReader(fh) if rec.get("file")}


def write_summary(path: str | Path, rows: dict[str, Row]) -> Path:
    """Write the rows (by absolute input path, sorted) atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, COLUMNS)
        w.writeheader()
        w.writerows(rows[k].to_csv() for k in sorted(rows))
    return Path(path)


_SEGMENTERS: dict[str | None, Segmenter] = {}
_LOCK = threading.Lock()


def _segmenter(model: str | None) -> Segmenter:
    """This process's segmenter for ``model``, built (the model loaded) on first use."""
    from .nets import load_model

    with _LOCK:
        if model not in _SEGMENTERS:
            _SEGMENTERS[model] = Segmenter(model=load_model(model, inference=True))
        return _SEGMENTERS[model]


def _one_line(e: BaseException, path: str) -> str:
    msg = str(e) if isinstance(e, InputError) else f"{path}: could not segment ({type(e).__name__}: {e})"
    return " ".join(msg.split())


def _traceback(e: BaseException) -> str:
    """The traceback of an unexpected error ("" for an :class:`InputError`)."""
    return "" if isinstance(e, InputError) else "".join(traceback.format_exception(e))


def _run_job(job: _Job, progress: Callable[[str], None] | None = None) -> Row:
    """Segment one scan; every failure becomes an error row."""
    t0 = time.perf_counter()
    row = Row(Path(job.path), "ok", input_stamp=job.stamp, settings=job.settings)
    try:
        if job.threads is not None:
            limit_threads(job.threads)
        seg, written = segment_file(job.path, Path(job.out) / job.sub, _segmenter(job.model), job.jaw,
                                    progress, **dict(job.options))
    except Exception as e:  # one line per failed file, never a traceback; the other files go on
        return replace(row, status="error", error=_one_line(e, job.path), traceback=_traceback(e),
                       seconds=time.perf_counter() - t0)
    return replace(row, jaw=seg.jaw, teeth=tuple(seg.teeth), confidence=seg.scan_confidence,
                   needs_review=seg.needs_review, warnings=tuple(seg.repairs),
                   outputs=tuple(str(Path(w).relative_to(job.out)) for w in written),
                   seconds=time.perf_counter() - t0)


def _run_dask_job(job: _Job) -> Row:
    """A job on a Dask worker: torch and numba threads shared out among the worker's threads."""
    from distributed import get_worker

    return _run_job(replace(job, threads=threads_per_worker(get_worker().state.nthreads)))


@contextmanager
def _executor(kind: str, workers: int, scheduler: str | None) -> Iterator[tuple[cf.Executor, Callable[[_Job], Row]]]:
    """A concurrent.futures executor and the job function to submit to it: a spawn process pool
    of ``workers`` (local) or a Dask client's executor (dask)."""
    if kind == "local":
        # spawn, not fork: torch's and numba's threads may already run in this process
        n = threads_per_worker(workers)
        with worker_environment(n), cf.ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"), initializer=limit_threads, initargs=(n,)
        ) as pool:
            yield pool, _run_job
        return
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--executor dask needs the packages dask and distributed (see requirements.txt)") from None
    try:
        client = Client(scheduler, set_as_default=False)
    except (OSError, ValueError, TypeError) as e:
        raise InputError(f"could not connect to the Dask scheduler {scheduler}: {' '.join(str(e).split())}") from None
    with client:
        yield client.get_executor(pure=False), _run_dask_job


def run_batch(
    inputs: Sequence[str | Path],
    out_dir: str | Path,
    *,
    workers: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
    jaw: str = "auto",
    model: str | Path | None = None,
    recursive: bool = False,
    summary: str | Path | None = None,
    progress: bool = True,
    on_row: Callable[[Row], None] | None = None,
    **options: object,
) -> list[Row]:
    """Segment every input (scan files; folders are expanded by :func:`find_scans`) into
    ``out_dir`` and return one :class:`Row` per scan, in input order.

    ``executor`` ``"local"`` runs ``workers`` processes (1: in this process, no pool);
    ``"dask"`` sends the jobs to the Dask scheduler at ``scheduler``. With ``summary`` (a CSV
    path, e.g. ``OUT/summary.csv``) finished scans are skipped (see the module's notes on resume)
    and the summary is kept up to date. ``on_row`` is called with each row as it arrives.
    ``options`` are further keyword arguments of :func:`toothseg.pipeline.segment_file`
    (``render=True``). A run of a folder, of several scans or with ``report`` also writes
    :func:`write_measurement_tables` (and with ``report`` the index page). A bad model raises
    :class:`~toothseg.errors.InputError` before any scan.
    """
    if workers < 1:
        raise InputError("--workers must be at least 1")
    if executor not in ("local", "dask"):
        raise InputError(f"unknown executor {executor!r}; expected local or dask")
    if executor == "dask" and not scheduler:
        raise InputError("--executor dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: not a folder (the output folder must be a folder or not exist yet)")
    remote = executor == "dask"
    scans = _expand(inputs, out, recursive)
    model_ = None if model is None else str(Path(model).resolve() if Path(model).exists() else model)
    opts = tuple(sorted(options.items()))
    defaults = {k: p.default for k, p in inspect.signature(segment_file).parameters.items()}
    settings = " ".join([f"jaw={jaw}", f"model={model_ or 'bundled'}",
                         *(f"{k}={v}" for k, v in opts if k not in defaults or v != defaults[k])])
    out_abs = str(out.resolve())

    prev = read_summary(summary) if summary is not None else {}
    rows = {k: r for k, r in prev.items() if Path(k).is_file()}  # scans outside this run keep their rows
    result: dict[int, Row] = {}
    todo: dict[int, _Job] = {}
    seen: dict[Path, Path] = {}
    for i, (path, sub) in enumerate(scans):
        key = (out / sub / path.stem).resolve()
        stamp = _stamp(path)
        if key in seen:
            result[i] = Row(path, "error", error=f"{path}: same output name as {seen[key]} ({out / sub / path.stem}.*); "
                                                 "rename one", input_stamp=stamp, settings=settings)
            continue
        seen[key] = path
        old = prev.get(str(path.resolve()))
        if (old is not None and old.status in _DONE and old.outputs and all((out / o).is_file() for o in old.outputs)
                and (old.reviewed or (old.input_stamp == stamp and old.settings == settings))):
            result[i] = replace(old, path=path, status="skipped")
            continue
        todo[i] = _Job(str(path.resolve()) if remote else str(path), out_abs if remote else str(out), sub, jaw,
                       model_, opts, None, stamp, settings)

    if todo:
        _segmenter(model_)  # a bad model fails here, once, before any scan; in-process runs use this one

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    saved = time.monotonic()

    def record(i: int, row: Row, save: bool = True) -> None:
        nonlocal saved
        result[i] = row
        rows[str(row.path.resolve())] = row
        if on_row is not None:
            on_row(row)
        if summary is not None and save and time.monotonic() - saved >= SAVE_EVERY_S:
            write_summary(summary, rows)
            saved = time.monotonic()

    columns = (TextColumn("segment"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.description}"))
    try:
        console = Console(stderr=True)  # not a terminal: no bar (rich would still write an empty line)
        with Progress(*columns, console=console, transient=True, disable=not (progress and console.is_terminal)) as bar:
            task = bar.add_task("", total=len(scans))
            for i in sorted(result):
                record(i, result[i], save=False)
                bar.advance(task)
            if executor == "local" and min(workers, len(todo)) <= 1:
                for i, job in todo.items():
                    def show(stage: str, name: str = Path(job.path).name) -> None:
                        bar.update(task, description=f"{name}: {stage}")

                    record(i, _run_job(job, show))
                    bar.advance(task)
            elif todo:
                with _executor(executor, min(workers, len(todo)), scheduler) as (ex, fn):
                    futures = {ex.submit(fn, job): i for i, job in todo.items()}
                    try:
                        for fut in cf.as_completed(futures):
                            i = futures[fut]
                            try:
                                row = fut.result()
                            except Exception as e:  # the worker itself died (memory, signal) or was lost
                                row = Row(Path(todo[i].path), "error", error=_one_line(e, todo[i].path),
                                          input_stamp=todo[i].stamp, settings=settings, traceback=_traceback(e))
                            record(i, replace(row, path=scans[i][0]))
                            bar.update(task, advance=1, description=scans[i][0].name)
                    except BaseException:
                        for fut in futures:
                            fut.cancel()
                        raise
    finally:
        if summary is not None:
            write_summary(summary, rows)
    done = [result[i] for i in range(len(scans))]
    report = bool(options.get("report"))
    if (summary is not None or len(scans) > 1 or report) and any(r.status in _DONE for r in done):
        write_measurement_tables(out, _result_docs(out, done), index=report)
    return done
