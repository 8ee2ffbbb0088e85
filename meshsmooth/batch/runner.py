"""Dataset-scale batch processing: every label map of a folder, on a local pool or Dask.

``run_batch(input_dir, out_dir)`` finds the label maps under ``input_dir``
(:func:`meshsmooth.batch.discovery.find_label_maps`), runs
:func:`meshsmooth.pipeline.run_pipeline` on each (:func:`process_case`) and
writes, per case, ``<out_dir>/<case>/`` with the
smoothed meshes and a ``metrics.json`` record; then ``results.csv`` (one row per
case and label, flat columns) and ``report.html`` (:mod:`meshsmooth.batch.report`).

Restartability
    Every file is written atomically (a temporary file in the same folder, then
    ``os.replace``). A case is *finished* when its ``metrics.json``, written last,
    exists and holds the same ``settings_hash`` (the pipeline settings and the
    meshsmooth version) and ``input_sha256`` (the label map's bytes) as the current
    run; finished cases are skipped on a rerun. A failing case writes ``error.json``
    and an error row, and does not stop the batch; it is retried on the next run.

Determinism
    ``results.csv`` rows are sorted by (case, label), columns are the identity
    columns, then every metric column sorted by name, then the timing columns
    (prefix ``timing.``, sorted) last. Floats are written with ``repr`` (round-trip
    exact). Runs on the local pool and on Dask therefore give byte-identical CSVs
    once the ``timing.*`` columns are dropped (:func:`read_results`,
    ``timing=False``); the timing columns are the only ones that differ.

Engines
    ``workers=N`` (default ``min(2, cores)``) uses a ``spawn`` process pool (fork
    is unsafe once numba's OpenMP or Dask threads exist); ``workers=0`` runs in the
    calling process. Every case runs with one numba thread (BLAS / OpenMP threads
    also capped to 1 in pool processes): the batch parallelises over cases, so N
    workers use N cores. Each new worker process pays numba's JIT compile once
    (about 10-30 s here); a long-lived Dask cluster pays it once per worker. ``scheduler=ADDRESS`` sends
    the cases to a running ``dask.distributed`` scheduler through
    ``dask.distributed.Client(ADDRESS)``; its workers must see ``input_dir`` and
    ``out_dir`` at the same paths (a shared file system).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from meshsmooth import __version__
from meshsmooth.batch.discovery import BatchCase, find_label_maps, hash_file
from meshsmooth.batch.report import write_report
from meshsmooth.batch.results import (
    RESULTS_FILE,
    TIMING_PREFIX,
    dump_json,
    flatten_record,
    read_json,
    read_results,
    write_atomic,
    write_results,
)
from meshsmooth.core.errors import ParameterError
from meshsmooth.io.nifti import load_labels
from meshsmooth.io.nifti_transforms import AFFINE_CHOICES
from meshsmooth.metrics.quality import compute_signed_volume
from meshsmooth.pipeline import run_pipeline, write_outputs
from meshsmooth.warmup import warm_up_on_first_compile

__all__ = [
    "BatchSettings",
    "BatchSummary",
    "process_case",
    "run_batch",
    "is_terminal",
    "default_workers",
    "METRICS_FILE",
    "ERROR_FILE",
    "REPORT_FILE",
    "MESH_FORMATS",
]


def is_terminal(stream) -> bool:
    """Whether ``stream`` is a terminal (False for a pipe, a file, or a stream without
    ``isatty`` or closed): progress bars are drawn only there."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


METRICS_FILE = "metrics.json"
ERROR_FILE = "error.json"
REPORT_FILE = "report.html"
MESH_FORMATS = ("obj", "stl", "ply")


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class BatchSettings:
    """Pipeline settings of a batch; their hash decides whether a case is finished.

    Parameters
    ----------
    selection : tuple of str, optional
        Labels (``"2"``) or region names (``"whole_tumor"``); default every label present.
    method : str, default: ``"taubin"``
        Smoothing method (a key of ``meshsmooth.smoothing.methods.SMOOTHING_METHODS``).
    iterations : int, default: 15
        Smoothing iterations, >= 0.
    params : tuple of (str, value), optional
        Method parameters (``lam``, ``mu``...), as sorted pairs.
    multilabel : bool, default: False
        One conforming multi-label surface instead of separate surfaces
        (``run_pipeline(multilabel=True)``).
    coarsen_factor : int or tuple of 3 int, default: 1
        Majority-pooling factor before meshing.
    schema : str, optional
        Label schema override (``"brats2015"``...); default detected per case.
    min_component_voxels : int, default: 0
        Multi-label only: components smaller than this are dropped.
    threshold : float, optional
        Read probability maps: voxels ``>= threshold`` become label 1.
    affine : {"auto", "sform", "qform", "itk"}, default: ``"auto"``
        Which header transform places the voxels (:func:`meshsmooth.io.nifti.load_labels`).
    fmt : {"stl", "obj", "ply"}, default: ``"stl"``
        Mesh file format.
    frame : {"RAS", "LPS"}, default: ``"RAS"``
        World frame of the written mesh files.
    """

    selection: tuple | None = None
    method: str = "taubin"
    iterations: int = 15
    params: tuple = ()
    multilabel: bool = False
    coarsen_factor: int | tuple = 1
    schema: str | None = None
    min_component_voxels: int = 0
    threshold: float | None = None
    affine: str = "auto"
    fmt: str = "stl"
    frame: str = "RAS"

    def __post_init__(self):
        if self.selection is not None:
            sel = (self.selection,) if isinstance(self.selection, (str, int)) else self.selection
            object.__setattr__(self, "selection", tuple(str(s) for s in sel))
        p = self.params.items() if isinstance(self.params, dict) else self.params
        object.__setattr__(self, "params", tuple(sorted((str(k), v) for k, v in p)))
        object.__setattr__(self, "multilabel", bool(self.multilabel))
        cf = self.coarsen_factor
        if not isinstance(cf, int):
            cf = tuple(int(x) for x in cf)
            cf = cf[0] if len(set(cf)) == 1 else cf
        object.__setattr__(self, "coarsen_factor", cf)
        if not isinstance(self.iterations, int) or isinstance(self.iterations, bool) or self.iterations < 0:
            raise ParameterError(f"iterations must be an integer >= 0, got {self.iterations!r}")
        fmt = str(self.fmt).lower()
        if fmt not in MESH_FORMATS:
            raise ParameterError(f"mesh format must be one of {MESH_FORMATS}, got {self.fmt!r}")
        object.__setattr__(self, "fmt", fmt)
        if self.frame not in ("RAS", "LPS"):
            raise ParameterError(f"frame must be 'RAS' or 'LPS', got {self.frame!r}")
        if self.affine not in AFFINE_CHOICES:
            raise ParameterError(f"affine must be one of {', '.join(AFFINE_CHOICES)}, got {self.affine!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["selection"] = list(self.selection) if self.selection is not None else None
        d["params"] = {k: v for k, v in self.params}
        if not isinstance(self.coarsen_factor, int):
            d["coarsen_factor"] = list(self.coarsen_factor)
        return d

    def pipeline_kwargs(self) -> dict:
        """Keyword arguments of :func:`meshsmooth.pipeline.run_pipeline`."""
        return {
            "selection": self.pipeline_selection(),
            "method": self.method,
            "iterations": self.iterations,
            "params": dict(self.params),
            "multilabel": self.multilabel,
            "coarsen_factor": self.coarsen_factor,
            "schema": self.schema,
            "min_component_voxels": self.min_component_voxels,
        }

    def digest(self) -> str:
        """SHA-256 of the settings and the meshsmooth version (JSON, sorted keys)."""
        blob = json.dumps({"settings": self.to_dict(), "meshsmooth": __version__}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()

    def pipeline_selection(self):
        """Selection as ``run_pipeline`` takes it (see :func:`meshsmooth.core.labels.resolve_selection`)."""
        if self.selection is None:
            return None
        if len(self.selection) == 1 and self.selection[0] in ("all", "labels", "regions"):
            return self.selection[0]
        return list(self.selection)


# --------------------------------------------------------------------------- one case


def _mesh_columns(item) -> dict:
    """``mesh.*`` columns computed here from the meshes and their provenance.

    They do not depend on the metrics' key names: the voxel truth, the label values,
    the mesh size and the signed volumes (mm^3) and volume errors (%) before and
    after smoothing, as a cross-check of ``before.*`` / ``after.*``.
    """
    orig, smooth = item.original, item.smoothed
    meta = dict(orig.meta or {})
    vc, vv = meta.get("voxel_count"), meta.get("voxel_volume_mm3")  # voxel_volume_mm3: one voxel
    truth = meta.get("voxel_truth_mm3")
    if truth is None and vc is not None and vv is not None:
        truth = float(vc) * float(vv)
    truth = float(truth) if truth is not None else None
    labs = meta.get("labels")
    cols = {
        "mesh.voxel_count": int(vc) if vc is not None else None,
        "mesh.voxel_truth_mm3": truth,
        "mesh.labels": json.dumps([int(x) for x in labs]) if labs is not None else None,
        "mesh.n_vertices": int(smooth.n_vertices),
        "mesh.n_faces": int(smooth.n_faces),
    }
    for tag, m in (("original", orig), ("smoothed", smooth)):
        vol = float(compute_signed_volume(m.vertices, m.faces)) if m.n_faces else 0.0
        cols[f"mesh.{tag}_volume_mm3"] = vol
        cols[f"mesh.{tag}_volume_error_pct"] = 100.0 * (vol - truth) / truth if truth else None
    return cols


def _error_record(case: BatchCase, settings_hash: str, input_sha: str | None, exc: BaseException, tb: str) -> dict:
    return {
        "case": case.name,
        "input": case.relpath,
        "status": "error",
        "error_type": type(exc).__name__,
        "error_message": str(exc),
        "traceback": tb,
        "settings_hash": settings_hash,
        "input_sha256": input_sha,
        "rows": [],
    }


@contextlib.contextmanager
def _one_numba_thread():
    """Run the block with numba's thread count at 1 (thread-local), then restore it.

    The batch parallelises over cases, one case per core, on every engine (a pool
    process, a Dask worker thread or process, this process): kernels that also
    spread over all cores would oversubscribe them.
    """
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency; scipy fallback then
        yield
        return
    prev = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(prev)


def _case_rows(case: BatchCase, result, volume) -> list:
    """One flat results row per label or region of a finished pipeline ``result``
    (sorted by name): identity columns, mesh columns and every metric."""
    rows = []
    for label, item in sorted(result.items.items()):
        row = {
            "case": case.name,
            "label": str(label),
            "status": "ok",
            "error_type": "",
            "error_message": "",
            "input": case.relpath,
        }
        row.update(_mesh_columns(item))
        row.update(flatten_record(dict(item.metrics or {})))
        # What the run's notes say (where 3D Slicer would place the voxels elsewhere,
        # dropped components...), and the header transform used, to filter a cohort by.
        row["case.notes"] = json.dumps(list(result.notes))
        row["case.affine_source"] = volume.meta.get("affine_source")
        rows.append(row)
    return rows


def process_case(case: BatchCase, out_dir, settings: BatchSettings, *, input_sha256: str | None = None) -> dict:
    """Run the pipeline on one case and write its folder; never raises for a bad case.

    Writes ``<out_dir>/<case.name>/`` : one mesh per label or region
    (``<case>_<label>.<fmt>``, the smoothed surface, world mm in ``settings.frame``)
    and, last, ``metrics.json``. On failure writes ``error.json`` instead (error type,
    message, traceback) and returns the same record.

    Parameters
    ----------
    case : BatchCase
    out_dir : str or os.PathLike
        Batch output folder.
    settings : BatchSettings
    input_sha256 : str, optional
        Digest of the input file if the caller already computed it.

    Returns
    -------
    dict
        The case record: ``case``, ``input``, ``status`` (``"ok"``/``"error"``),
        ``settings``, ``settings_hash``, ``input_sha256``, ``rows`` (one flat dict
        per label) and ``timing``; error records carry ``error_type`` and
        ``error_message``.
    """
    t0 = time.perf_counter()
    started = time.time()
    case_dir = Path(out_dir) / case.name
    settings_hash = settings.digest()
    stale = case_dir / METRICS_FILE
    try:
        case_dir.mkdir(parents=True, exist_ok=True)
        # A stale record must not mark the case finished while its meshes are rewritten.
        if stale.exists():
            stale.unlink()
        sha = input_sha256 or hash_file(case.path)
        volume = load_labels(case.path, name=case.name, threshold=settings.threshold, affine=settings.affine)
        t1 = time.perf_counter()
        with _one_numba_thread():
            result = run_pipeline(volume, **settings.pipeline_kwargs())
        t2 = time.perf_counter()
        # The same outputs as `meshsmooth run` (meshes, then the pipeline's metrics.json),
        # each atomic; the batch record below replaces that metrics.json last, and only a
        # record with this run's settings_hash marks the case finished.
        written = write_outputs(result, case_dir, fmt=settings.fmt, frame=settings.frame)
        files = sorted(p.name for p in written if p.name != METRICS_FILE)
        t3 = time.perf_counter()
        rows = _case_rows(case, result, volume)
        timing = {"load_s": t1 - t0, "pipeline_s": t2 - t1, "write_s": t3 - t2, "total_s": time.perf_counter() - t0}
        step_times = {TIMING_PREFIX + "case_" + k: v for k, v in timing.items()}
        step_times.update(
            {TIMING_PREFIX + "pipeline_" + str(k) + "_s": float(v) for k, v in (result.timings or {}).items()}
        )
        for row in rows:
            row.update(step_times)
        record = {
            **result.metrics_record(),
            "case": case.name,
            "input": case.relpath,
            "status": "ok",
            "frame": settings.frame,
            "settings": settings.to_dict(),
            "settings_hash": settings_hash,
            "input_sha256": sha,
            "pipeline_settings": result.settings,
            "labels_present": volume.present_labels,
            "files": files,
            "rows": rows,
            "timing": timing,
            "worker": {"pid": os.getpid(), "host": socket.gethostname(), "started_unix": started},
        }
        err = case_dir / ERROR_FILE
        if err.exists():
            err.unlink()
        write_atomic(case_dir / METRICS_FILE, dump_json(record))
        return record
    except Exception as exc:  # a bad case is recorded, not raised: the batch goes on
        record = _error_record(case, settings_hash, input_sha256, exc, traceback.format_exc())
        record["settings"] = settings.to_dict()
        record["timing"] = {"total_s": time.perf_counter() - t0}
        try:
            write_atomic(case_dir / ERROR_FILE, dump_json(record))
        except OSError:
            pass
        return record


def _finished_record(case: BatchCase, out_dir: Path, settings_hash: str, sha: str) -> dict | None:
    rec = read_json(out_dir / case.name / METRICS_FILE)
    if (
        isinstance(rec, dict)
        and rec.get("status") == "ok"
        and rec.get("settings_hash") == settings_hash
        and rec.get("input_sha256") == sha
    ):
        return rec
    return None


# --------------------------------------------------------------------------- the batch


@dataclass
class BatchSummary:
    """What :func:`run_batch` did.

    Attributes
    ----------
    records : list of dict
        One record per case (finished earlier or now), sorted by case name.
    processed, skipped, failed : int
        Cases run now, cases already finished (skipped), cases that failed now.
    results_csv, report_html : Path
    """

    records: list = field(default_factory=list)
    processed: int = 0
    skipped: int = 0
    failed: int = 0
    results_csv: Path | None = None
    report_html: Path | None = None
    wall_s: float = 0.0

    @property
    def n_cases(self) -> int:
        return len(self.records)


def default_workers() -> int:
    """``min(2, cores)``: the default size of the local pool."""
    return max(1, min(2, os.cpu_count() or 1))


_THREAD_ENV = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMBA_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)


def _init_worker(notice: bool = False) -> None:
    # Set before the worker runs numpy/numba: N workers then use N cores, not N x cores.
    for k in _THREAD_ENV:
        os.environ[k] = "1"
    # Unpickling this initializer may already have imported numba, which read its
    # thread count (all cores) then. numba re-reads the environment only when it
    # next compiles; if a cached parallel kernel launched its threads before that,
    # the re-read raises ("Cannot set NUMBA_NUM_THREADS ... once the threads have
    # been launched") and the kernel falls back to scipy for the rest of the worker
    # (seen with a cache half filled: ~1e-15 different results). Re-read it now,
    # before any thread is launched.
    import sys

    if "numba" in sys.modules:
        try:
            from numba.core import config

            config.reload_config()
        except Exception:  # pragma: no cover - numba internals moved: keep numba's reading
            pass
    if notice:  # a fresh install: say why the first cases take long (stderr is the parent's)

        def notify(_):
            lead = "\n" if is_terminal(sys.stderr) else ""  # off the parent's progress bar line
            print(
                f"{lead}meshsmooth batch: worker {os.getpid()} is compiling the numba kernels on their first "
                "use; its first case takes up to a minute, later ones seconds",
                file=sys.stderr,
                flush=True,
            )

        warm_up_on_first_compile(notify, start_child=False)


def _run_local(todo, out_dir, settings, workers, on_done, notice=False):
    if workers == 0:
        for case, sha in todo:
            on_done(case, process_case(case, out_dir, settings, input_sha256=sha))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # fork after numba/BLAS/dask threads can deadlock
    with ProcessPoolExecutor(
        max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_init_worker, initargs=(notice,)
    ) as pool:
        futs = {pool.submit(process_case, case, str(out_dir), settings, input_sha256=sha): case for case, sha in todo}
        try:
            for fut in as_completed(futs):
                case = futs[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # the worker process died (memory, signal)
                    rec = _error_record(case, settings.digest(), None, exc, traceback.format_exc())
                    write_atomic(Path(out_dir) / case.name / ERROR_FILE, dump_json(rec))
                on_done(case, rec)
        except BaseException:
            # Ctrl-C: drop the queued cases (finished ones are on disk; a rerun resumes).
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_dask(todo, out_dir, settings, scheduler, on_done):
    from dask.distributed import Client, as_completed

    own = not hasattr(scheduler, "submit")
    client = Client(scheduler) if own else scheduler
    try:
        futs = {}
        for case, sha in todo:
            f = client.submit(
                process_case,
                case,
                str(out_dir),
                settings,
                input_sha256=sha,
                pure=False,
                key=f"meshsmooth-case-{case.name}-{os.urandom(4).hex()}",
            )
            futs[f] = case
        try:
            for fut in as_completed(list(futs)):
                case = futs[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # a worker was lost, or the task could not be run
                    rec = _error_record(case, settings.digest(), None, exc, traceback.format_exc())
                    write_atomic(Path(out_dir) / case.name / ERROR_FILE, dump_json(rec))
                on_done(case, rec)
        except BaseException:
            client.cancel(list(futs))
            raise
    finally:
        if own:
            client.close()


def _output_folder(input_dir, out_dir) -> tuple[Path, Path]:
    """The resolved input and output folders; the output folder is made if absent.

    Raises
    ------
    ParameterError
        ``out_dir`` is the input folder, or a file.
    """
    out = Path(out_dir).resolve()
    inp = Path(input_dir).resolve()
    if out == inp:
        raise ParameterError(f"--out {out} must differ from the input folder {inp}")
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out {out} is a file; expected a folder (new or from an earlier batch)")
    out.mkdir(parents=True, exist_ok=True)
    return inp, out


def _finished_and_todo(cases, out: Path, settings_hash: str) -> tuple[dict, list]:
    """``(done, todo)``: the records of the cases already finished in ``out`` with these
    settings and input bytes (case name -> record), and ``(case, input sha256)`` of the
    others, largest file first (the long cases start early, so a pool does not idle
    at the end)."""
    done: dict[str, dict] = {}
    todo = []
    for case in cases:
        sha = hash_file(case.path)
        rec = _finished_record(case, out, settings_hash, sha)
        if rec is not None:
            done[case.name] = rec
        else:
            todo.append((case, sha))
    todo.sort(key=lambda cs: (-os.path.getsize(cs[0].path), cs[0].name))
    return done, todo


def run_batch(
    input_dir,
    out_dir,
    *,
    settings: BatchSettings | None = None,
    workers: int | None = None,
    scheduler=None,
    progress: bool = True,
    report: bool = True,
) -> BatchSummary:
    """Process every label map under ``input_dir`` into ``out_dir``; restartable.

    Parameters
    ----------
    input_dir : str or os.PathLike
        Folder searched recursively (:func:`find_label_maps`).
    out_dir : str or os.PathLike
        Output folder: ``<case>/`` per case, ``results.csv``, ``report.html``.
    settings : BatchSettings, optional
        Pipeline settings (default ``BatchSettings()``: every label, Taubin, 15 iterations, STL).
    workers : int, optional
        Size of the local process pool, >= 0 (default ``min(2, cores)``; 0 runs in
        this process). Ignored when ``scheduler`` is given.
    scheduler : str or dask.distributed.Client, optional
        Address of a running Dask scheduler (``"tcp://host:8786"``) or a client.
    progress : bool, default: True
        Show progress on stderr: a tqdm bar where stderr is a terminal, else one
        line per finished case (a log file would collect every redraw of a bar).
    report : bool, default: True
        Write ``report.html`` (:func:`meshsmooth.batch.report.write_report`).

    Returns
    -------
    BatchSummary

    Raises
    ------
    InputFileError
        ``input_dir`` is not a folder or holds no label map.
    ParameterError
        ``workers`` is negative or not an integer.
    """
    t_start = time.perf_counter()
    settings = settings or BatchSettings()
    if workers is None:
        workers = default_workers()
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 0:
        raise ParameterError(f"workers must be an integer >= 0 (0 = run in this process), got {workers!r}")
    cases = find_label_maps(input_dir)
    inp, out = _output_folder(input_dir, out_dir)
    done, todo = _finished_and_todo(cases, out, settings.digest())
    summary = BatchSummary(skipped=len(done))

    from tqdm.auto import tqdm

    terminal = is_terminal(sys.stderr)
    bar = tqdm(
        total=len(cases),
        initial=len(done),
        desc="meshsmooth batch",
        unit="case",
        file=sys.stderr,
        disable=not (progress and terminal),
        dynamic_ncols=True,
    )

    def on_done(case, rec):
        done[case.name] = rec
        summary.processed += 1
        if rec.get("status") != "ok":
            summary.failed += 1
            bar.write(f"{case.name}: {rec.get('error_type')}: {rec.get('error_message')}", file=sys.stderr)
        bar.set_postfix(failed=summary.failed, refresh=False)
        bar.update(1)
        if progress and not terminal:
            print(
                f"meshsmooth batch: {len(done)}/{len(cases)} cases done ({summary.failed} failed), "
                f"last {case.name}: {rec.get('status')}",
                file=sys.stderr,
                flush=True,
            )

    try:
        if todo:
            if scheduler is not None:
                _run_dask(todo, out, settings, scheduler, on_done)
            else:
                _run_local(todo, out, settings, workers, on_done, notice=progress)
    finally:
        bar.close()

    summary.records = [done[c.name] for c in cases if c.name in done]
    summary.results_csv = write_results(summary.records, out / RESULTS_FILE)
    if report:
        summary.report_html = write_report(
            read_results(summary.results_csv),
            out / REPORT_FILE,
            title=f"meshsmooth batch: {inp.name}",
            settings=settings.to_dict(),
        )
    summary.wall_s = time.perf_counter() - t_start
    return summary
