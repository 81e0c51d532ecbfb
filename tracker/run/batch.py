"""``tracker batch``: many recordings on local processes or a Dask cluster, and their summary.

Owns the batch orchestration only: which recordings, where their outputs go, whether they
are up to date, running them in isolated workers, and the per-batch summary. Each
recording is run by :func:`run_job` (a worker), which loads its config itself and calls
``pipeline.run_to_files``; the coordinator sends a worker only a :class:`Job` (paths and
``--set`` strings) and gets back a small row dict. Nothing large crosses a process or the
network; outputs are written by the worker, so on a Dask cluster the configs, inputs and
``--out-dir`` must be on a filesystem the workers share (same paths), and the workers need
``tracker`` installed (``pip install 'tracker[cluster]'``).

Outputs in ``--out-dir`` (DIR)
    ``<name>.rrd`` and ``<name>.csv`` per recording (``name`` from the config), a sidecar
    ``<name>.batch.json`` (the recording's summary row and what produced it; written last,
    it marks the outputs complete), ``summary.csv`` (one row per recording, in the order the
    configs were given, columns :data:`SUMMARY_COLUMNS`) and ``summary.rrd`` (the same figures
    as time series over the ``recording`` sequence timeline, written by
    ``rerun_log.write_batch_summary``). A worker writes to hidden ``.<name>.<token>.partial.*`` files
    and renames them when the run succeeded: an output is whole or absent.

Names
    Two recordings with the same name (compared case-insensitively, for case-insensitive
    filesystems), or a recording named ``summary``, get a suffix ``-2``, ``-3``, ... in the
    order the configs were given (explicit CONFIGs first, then ``--glob`` matches sorted);
    a warning says so. The same config file given twice (same resolved path) runs once. A
    recording's log lines start with its name (``tracker: WARNING: take3: ...``).

Up to date (skipped unless ``--force``)
    A recording is skipped, status ``skipped``, when its ``.rrd``, ``.csv`` and sidecar exist,
    the sidecar records the same config path, ``--set`` overrides and image setting, and no
    input (config, calibration, keypoint folders and every file in them, keypoints CSV,
    videos or image folders, reference) was modified after that run started. Its row shows
    the figures of the run that made the outputs; ``wall_s`` is empty (nothing ran). A change
    of the tracker's own code is not detected: use ``--force``.

Failures
    A recording that fails (a ``TrackerError``: its one-line message; anything else: the
    exception type and message; a worker process that dies: "worker process died") gets
    status ``error`` and its message; the others go on. A recording that tracked no frame at
    all fails too, with the one line ``tracker run`` prints ("no frame of take.toml could be
    tracked: cam_01: no people in 100 of 100 frames (first: ...)"); its outputs are kept for
    review, without a sidecar, so the next batch runs it again. :func:`command` returns 1 when
    any recording failed, else 0; the summary is written either way.

Executors
    Local (default): ``--workers`` lanes, each a single-process ``ProcessPoolExecutor`` with the
    ``spawn`` start method (no fork of a process holding numba/OpenCV threads). A lane is
    reused for the next recording; a lane whose process dies is replaced, so a crash fails
    only the recording it was running. With ``--scheduler tcp://HOST:PORT``:
    ``dask.distributed.Client(address)`` runs the same worker function (one task per recording,
    ``pure=False``); dask is imported only then. Dask has no lanes: a worker process that dies
    makes the scheduler retry its tasks elsewhere, up to ``distributed.scheduler.allowed-failures``
    times, then the recording is reported as ``KilledWorker: ...``; a recording that was running or
    queued on the same worker can be reported failed too (a rerun picks it up, its outputs being
    absent or stale). A retried task may run twice; per-attempt temporary names keep the
    attempts' files apart and the last rename wins (the outputs are the same).
"""

from __future__ import annotations

import contextlib
import csv
import glob as globmod
import io
import json
import logging
import math
import multiprocessing
import os
import secrets
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tracker.errors import ConfigError, MediaError, NothingTrackedError, TrackerError
from tracker.io.config import RecordingConfig, load_config
from tracker.run.cores import usable_cores

log = logging.getLogger(__name__)

#: Columns of summary.csv, in order. Figures: frames (count), frames_flagged (count), L (height /
#: 180 cm), height_cm, median_residual_m (median closing residual of the chosen candidates, metres),
#: median_arm_error_mm (elbows and shoulders of the exported track against the config's reference,
#: when it has one), wall_s (worker wall time, seconds: config load, run and output writing).
SUMMARY_COLUMNS: tuple[str, ...] = ("config", "name", "frames", "frames_flagged", "L", "height_cm",
                                    "median_residual_m", "median_arm_error_mm", "wall_s", "verdict", "status", "error")
FIGURES: tuple[str, ...] = SUMMARY_COLUMNS[2:9]
STATUSES: tuple[str, ...] = ("ok", "error", "skipped")
#: Output stems a recording may not take (they would clash with the batch's own files).
RESERVED_NAMES: tuple[str, ...] = ("summary",)
SIDECAR_SUFFIX = ".batch.json"
SIDECAR_VERSION = 1
_MAX_ERROR_CHARS = 500


# ----------------------------------------------------------------------------- jobs and rows
@dataclass(frozen=True)
class Job:
    """What a worker needs to run one recording: strings and a flag only (pickled to workers).

    config : the config TOML, absolute path.
    name : output stem in ``out_dir`` (the config's name, suffixed if it collided).
    overrides : ``section.key=value`` strings applied by ``load_config``.
    out_dir : the batch's output folder, absolute path.
    images : store camera images in the .rrd (and the config's ``output.images``).
    threads : numba threads the worker's parallel kernels may use (None: numba's default, every
        core); the batch sets it so that recordings run side by side do not oversubscribe cores.
    """

    config: str
    name: str
    overrides: tuple[str, ...]
    out_dir: str
    images: bool = True
    threads: int | None = None

    @property
    def rrd(self) -> Path:
        return Path(self.out_dir) / f"{self.name}.rrd"

    @property
    def csv(self) -> Path:
        return Path(self.out_dir) / f"{self.name}.csv"

    @property
    def sidecar(self) -> Path:
        return Path(self.out_dir) / f"{self.name}{SIDECAR_SUFFIX}"

    def partial(self, ext: str, token: str) -> Path:
        """Hidden temporary output ``.<name>.<token>.partial.<ext>`` (names never start with a dot;
        the token, unique per attempt, keeps two attempts of one job, e.g. a Dask retry, apart)."""
        return Path(self.out_dir) / f".{self.name}.{token}.partial.{ext}"

    def key(self) -> dict:
        """What made the outputs: a rerun with a different key is not up to date."""
        return {"config": self.config, "overrides": list(self.overrides), "images": bool(self.images)}


def empty_row(config: str, name: str) -> dict:
    """A summary row with every figure unknown (empty)."""
    row = {c: "" for c in SUMMARY_COLUMNS}
    row["config"], row["name"] = str(config), str(name)
    return row


def one_line(text: str) -> str:
    """Whitespace folded to single spaces, cut to 500 characters."""
    s = " ".join(str(text).split())
    return s if len(s) <= _MAX_ERROR_CHARS else s[:_MAX_ERROR_CHARS - 3] + "..."


def error_message(exc: BaseException) -> str:
    """One line: a TrackerError's own message, else ``Type: message``."""
    if isinstance(exc, TrackerError):
        return one_line(str(exc))
    msg = str(exc)
    return one_line(f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__)


def error_row(job: Job, message: str, wall_s: float | None = None) -> dict:
    row = empty_row(job.config, job.name)
    row["status"], row["error"] = "error", one_line(message)
    if wall_s is not None:
        row["wall_s"] = round(float(wall_s), 3)
    return row


def _finite(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def result_figures(result) -> dict:
    """The :data:`FIGURES` but ``wall_s`` of a ``pipeline.RunResult``, and its verdict on itself
    (``consistent``, ``doubtful (why)`` or ``failed (why)``); unknown values are None. The residual is
    the offline choice's when there is one, else the online one's (frames without a choice left out)."""
    s = result.summary
    idx = result.offline_index if result.offline_index is not None else result.online_index
    res = [float(c.residual[i]) for c, i in zip(result.candidates, np.asarray(idx).tolist()) if i >= 0]
    res = [r for r in res if math.isfinite(r)]
    err = s.get("median_arm_error_mm") or {}
    arm = err.get("final" if result.smoothed is not None else "online")
    return {
        "frames": int(s.get("frames", len(result.candidates))),
        "frames_flagged": int(s.get("frames_flagged", 0)),
        "L": _finite(s.get("L")),
        "height_cm": _finite(s.get("height_cm")),
        "median_residual_m": float(np.median(res)) if res else None,
        "median_arm_error_mm": _finite(arm),
        "verdict": (s.get("verdict") or "").removeprefix("verdict: ") or None,
    }


# ----------------------------------------------------------------------------- the worker
def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)


class _NameRecords(logging.Filter):
    """A handler filter that starts each record of one thread with its recording's name, once."""

    def __init__(self, name: str, thread: int):
        super().__init__()
        self.prefix, self.thread = f"{name}: ", thread

    def filter(self, record: logging.LogRecord) -> bool:
        if record.thread == self.thread and not getattr(record, "batch_named", False):
            record.msg, record.batch_named = self.prefix + str(record.msg), True
        return True


@contextlib.contextmanager
def _log_lines_named(name: str):
    """While a job runs, its log lines say which recording they are about (``tracker: WARNING:
    take3: cam_01: no people in ...``): lanes run side by side and share the terminal. A spawned
    lane has no handler of its own (Python printed the bare message): it gets the CLI's format."""
    from tracker.run.progress import CliFormatter, LogHandler

    root = logging.getLogger()
    added = None
    if not root.handlers:
        added = LogHandler()
        added.setFormatter(CliFormatter())
        root.addHandler(added)
    named = _NameRecords(name, threading.get_ident())
    handlers = list(root.handlers)
    for h in handlers:
        h.addFilter(named)
    try:
        yield
    finally:
        for h in handlers:
            h.removeFilter(named)
        if added is not None:
            root.removeHandler(added)


def run_job(job: Job) -> dict:
    """Run one recording (:func:`_run_job`), its log lines naming it (:func:`_log_lines_named`)."""
    with _log_lines_named(job.name):
        return _run_job(job)


def _run_job(job: Job) -> dict:
    """Run one recording to ``<name>.rrd`` and ``<name>.csv`` in ``job.out_dir``; return its summary row.

    Never raises for a failing recording: a ``TrackerError`` or any other ``Exception`` becomes a
    row with status ``error`` and the one-line message (partial outputs are removed; outputs of
    an earlier run are left as they were). ``KeyboardInterrupt`` propagates. The tracking mode
    (offline or online) is the config's ``tracking.mode``.
    """
    t0 = time.perf_counter()
    started_ns = time.time_ns()
    token = f"{os.getpid()}-{secrets.token_hex(4)}"
    part_rrd, part_csv = job.partial("rrd", token), job.partial("csv", token)
    from tracker.review.rerun_log import partial_path   # the sink's own file while it writes part_rrd

    try:
        from tracker.run.pipeline import check_tracked, run_to_files

        if job.threads:   # at most that many numba threads in this thread's parallel regions
            import numba

            numba.set_num_threads(max(1, min(int(job.threads), numba.config.NUMBA_NUM_THREADS)))
        cfg = load_config(job.config, job.overrides)
        offline = cfg.tracking.mode == "offline"
        images = bool(cfg.output.images and job.images)
        Path(job.out_dir).mkdir(parents=True, exist_ok=True)
        result = run_to_files(cfg, out=part_rrd, exports=[part_csv], offline=offline, images=images,
                              progress=False)
        if result.interrupted:
            raise TrackerError("interrupted by a signal; outputs discarded", path=job.config)
        os.replace(part_rrd, job.rrd)
        os.replace(part_csv, job.csv)
        row = empty_row(job.config, job.name)
        row.update({k: ("" if v is None else v) for k, v in result_figures(result).items()})
        row["wall_s"] = round(time.perf_counter() - t0, 3)
        try:
            check_tracked(result, cfg)
        except NothingTrackedError as exc:
            # failed, with its reason; its outputs stay for review, and without a sidecar the
            # next batch runs it again
            row["status"], row["error"] = "error", error_message(exc)
            return row
        row["status"] = "ok"
        _write_json_atomic(job.sidecar, {"version": SIDECAR_VERSION, "key": job.key(), "started_ns": started_ns,
                                         "row": row})
        return row
    except TrackerError as exc:
        return error_row(job, error_message(exc), time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - one recording's crash must not stop the batch
        log.error("%s: unexpected failure", job.config, exc_info=True)
        return error_row(job, error_message(exc), time.perf_counter() - t0)
    finally:
        for p in (part_rrd, partial_path(part_rrd), part_csv):
            try:
                p.unlink(missing_ok=True)
            except OSError:
                pass


# ----------------------------------------------------------------------------- planning
def expand_configs(configs: Sequence[str | os.PathLike], pattern: str | None = None) -> list[Path]:
    """CONFIG arguments, then the sorted ``--glob`` matches (``**`` recursive); duplicates dropped.

    Raises ConfigError when nothing is given, or the pattern matches no file.
    """
    paths = [Path(c) for c in configs]
    if pattern is not None:
        matches = sorted(p for p in globmod.glob(pattern, recursive=True) if Path(p).is_file())
        if not matches:
            raise ConfigError(f"pattern {pattern!r} matches no config file", field="--glob")
        paths += [Path(p) for p in matches]
    if not paths:
        raise ConfigError("give config files or --glob PATTERN", field="CONFIG")
    out, seen = [], set()
    for p in paths:
        key = os.path.normcase(os.path.abspath(p))
        if key in seen:
            log.warning("%s is given twice; running it once", p)
            continue
        seen.add(key)
        out.append(p)
    return out


@dataclass(frozen=True)
class Planned:
    """One recording of the batch: its job, its checked config (None if it failed), or its error."""

    job: Job
    cfg: RecordingConfig | None
    error: str | None = None


def assign_names(names: Sequence[str]) -> list[str]:
    """Unique output stems: repeats (case-insensitively) and reserved names get ``-2``, ``-3``, ...

    >>> assign_names(["a", "b", "A", "a", "summary"])
    ['a', 'b', 'A-2', 'a-3', 'summary-2']
    """
    taken = {n.casefold() for n in RESERVED_NAMES}
    wanted = [n.casefold() for n in names]
    out = []
    for n in names:
        k = 1
        while True:
            cand = n if k == 1 else f"{n}-{k}"
            # a suffixed name must not take the name another config asks for by itself
            if cand.casefold() not in taken and (k == 1 or cand.casefold() not in wanted):
                break
            k += 1
        taken.add(cand.casefold())
        if cand != n:
            log.warning("recording name %r is taken in this batch; its outputs are named %r", n, cand)
        out.append(cand)
    return out


def plan_jobs(configs: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
              overrides: Sequence[str] = (), images: bool = True) -> list[Planned]:
    """Check every config (``load_config``, files included) and give each a unique output name.

    A config that fails the check becomes a Planned with ``cfg=None`` and its one-line error, so
    it is reported without reaching a worker. It keeps its own name (and reserves it) when the
    config itself parses; otherwise it is labelled by the config file's stem and reserves nothing.
    """
    out_abs = os.path.abspath(out_dir)
    parsed: list[tuple[str, str | None, RecordingConfig | None, str | None]] = []
    for c in configs:
        path = os.path.abspath(c)
        try:
            cfg = load_config(path, overrides)
            parsed.append((path, cfg.name, cfg, None))
        except TrackerError as exc:
            try:
                name = load_config(path, overrides, check_files=False).name
            except TrackerError:
                name = None
            parsed.append((path, name, None, error_message(exc)))
    names = iter(assign_names([n for _, n, _, _ in parsed if n is not None]))
    plan = []
    for path, name, cfg, err in parsed:
        stem = next(names) if name is not None else Path(path).stem
        plan.append(Planned(Job(path, stem, tuple(overrides), out_abs, bool(images)), cfg, err))
    return plan


def input_paths(cfg: RecordingConfig) -> list[Path]:
    """Every file or folder a recording reads: config, calibration, keypoints, videos, reference."""
    paths = [cfg.source, cfg.cameras.calibration, *cfg.keypoints.paths.values(), cfg.keypoints.csv,
             *cfg.video.paths.values(), cfg.reference.path]
    return [Path(p) for p in paths if p is not None]


def latest_mtime_ns(paths: Iterable[Path]) -> int | None:
    """Newest modification time (ns) over the paths, folders walked recursively; None if one is missing."""
    newest = 0
    stack = [str(p) for p in paths]
    try:
        while stack:
            p = stack.pop()
            newest = max(newest, os.stat(p).st_mtime_ns)
            if os.path.isdir(p):
                with os.scandir(p) as it:
                    for e in it:
                        if e.is_dir(follow_symlinks=True):
                            stack.append(e.path)
                        else:
                            newest = max(newest, e.stat().st_mtime_ns)
    except OSError:
        return None
    return newest


def up_to_date_row(job: Job, cfg: RecordingConfig) -> dict | None:
    """The recorded row (status ``skipped``, ``wall_s`` empty) if the job's outputs are up to date, else None."""
    if not (job.rrd.is_file() and job.csv.is_file() and job.sidecar.is_file()):
        return None
    try:
        side = json.loads(job.sidecar.read_text(encoding="utf-8"))
        if side.get("version") != SIDECAR_VERSION or side.get("key") != job.key():
            return None
        started = int(side["started_ns"])
        row = dict(side["row"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    newest = latest_mtime_ns(input_paths(cfg))
    if newest is None or newest > started:
        return None
    out = empty_row(job.config, job.name)
    out.update({k: row.get(k, "") for k in (*FIGURES, "verdict")})
    out["wall_s"], out["status"], out["error"] = "", "skipped", ""
    return out


# ----------------------------------------------------------------------------- executors
Worker = Callable[[Job], dict]
OnRow = Callable[[dict], None]
OnDone = Callable[[Job, dict], None]


def run_local(jobs: Sequence[Job], worker: Worker, n_workers: int, on_done: OnDone) -> None:
    """Run jobs on ``n_workers`` lanes (module docstring, Executors); ``on_done(job, row)`` as each ends."""
    pending = list(reversed(jobs))
    n = max(1, min(int(n_workers), len(jobs)))
    lanes: list[ProcessPoolExecutor | None] = [None] * n
    free = list(range(n))
    running: dict = {}
    ctx = multiprocessing.get_context("spawn")
    try:
        while pending or running:
            while pending and free:
                i = free.pop()
                if lanes[i] is None:
                    lanes[i] = ProcessPoolExecutor(max_workers=1, mp_context=ctx)
                job = pending.pop()
                running[lanes[i].submit(worker, job)] = (i, job)
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in done:
                i, job = running.pop(fut)
                try:
                    row = fut.result()
                except BrokenProcessPool:
                    row = error_row(job, "worker process died (crashed or killed) while running this recording")
                    lanes[i].shutdown(wait=False)
                    lanes[i] = None
                except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result: this job only
                    row = error_row(job, error_message(exc))
                free.append(i)
                on_done(job, row)
    finally:
        for lane in lanes:
            if lane is not None:
                lane.shutdown(wait=True, cancel_futures=True)


def run_dask(jobs: Sequence[Job], worker: Worker, address: str, on_done: OnDone, *,
             timeout_s: float = 20.0) -> None:
    """Run jobs on the dask.distributed scheduler at ``address`` (one task per job)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("needs dask.distributed, which is not installed: pip install 'tracker[cluster]'",
                          field="--scheduler") from None
    try:
        client = Client(address, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"cannot connect to the scheduler {address!r} ({error_message(exc)})",
                          field="--scheduler") from None
    with client:
        futures = {client.submit(worker, job, pure=False): job for job in jobs}
        for fut in as_completed(list(futures)):
            job = futures.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, lost connection...: this job only
                row = error_row(job, error_message(exc))
            fut.release()  # a result held by a worker that dies later would be recomputed
            on_done(job, row)


# ----------------------------------------------------------------------------- summary files
def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def summary_csv_text(rows: Sequence[dict]) -> str:
    """summary.csv content: header :data:`SUMMARY_COLUMNS`, one line per row, unknown cells empty."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_COLUMNS)
    for r in rows:
        w.writerow([_cell(r.get(c, "")) for c in SUMMARY_COLUMNS])
    return buf.getvalue()


def write_summary(out_dir: str | os.PathLike, rows: Sequence[dict]) -> tuple[Path, Path]:
    """Write ``summary.csv`` (atomically) and ``summary.rrd`` in out_dir; returns both paths."""
    from tracker.review.rerun_log import write_batch_summary

    out = Path(out_dir)
    path = out / "summary.csv"
    tmp = out / ".summary.csv.tmp"
    try:
        tmp.write_text(summary_csv_text(rows), encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise MediaError(f"cannot write the summary ({exc.strerror})", path=path) from None
    rrd = out / "summary.rrd"
    write_batch_summary(rrd, rows)
    return path, rrd


def read_summary(path: str | os.PathLike) -> list[dict]:
    """summary.csv back as a list of dicts of strings."""
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# ----------------------------------------------------------------------------- the batch
def run_batch(configs: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *, overrides: Sequence[str] = (),
              workers: int | None = None, scheduler: str | None = None, force: bool = False, images: bool = True,
              worker: Worker = run_job, on_row: OnRow | None = None) -> list[dict]:
    """Run a batch and write its summary; returns the rows in config order.

    Parameters
    ----------
    configs : config TOML paths (see :func:`expand_configs` for ``--glob``).
    out_dir : output folder (created).
    overrides : ``--set`` strings applied to every config.
    workers : local worker processes (default: the cores this process may use,
        ``run.cores.usable_cores``); ignored with ``scheduler``.
    scheduler : ``tcp://HOST:PORT`` of a dask.distributed scheduler, or None for local processes.
    force : rerun recordings whose outputs are up to date.
    images : store camera images in the .rrd files (the configs' ``output.images`` too).
    worker : the function run per job (tests inject stand-ins; must be importable by workers).
    on_row : called in the coordinator with each row as it completes (progress).
    """
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"must be an integer >= 1, got {workers!r}", field="--workers")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MediaError(f"cannot create the output folder ({exc.strerror})", path=out) from None
    plan = plan_jobs(configs, out, overrides=overrides, images=images)
    rows: dict[int, dict] = {}
    index: dict[tuple[str, str], int] = {}
    todo: list[Job] = []
    notify = on_row or (lambda row: None)
    for k, p in enumerate(plan):
        if p.cfg is None:
            rows[k] = error_row(p.job, p.error or "cannot read the config")
            notify(rows[k])
            continue
        row = None if force else up_to_date_row(p.job, p.cfg)
        if row is not None:
            rows[k] = row
            notify(row)
            continue
        index[(p.job.config, p.job.name)] = k
        todo.append(p.job)

    def done(job: Job, row: dict) -> None:
        row = {**empty_row(job.config, job.name), **row, "config": job.config, "name": job.name}
        if row.get("status") not in STATUSES:
            row["status"], row["error"] = "error", f"the worker returned status {row.get('status')!r}"
        rows[index[(job.config, job.name)]] = row
        notify(row)

    if todo:
        if scheduler:
            # parallelism on a cluster is across recordings: one numba thread per task
            run_dask([replace(j, threads=1) for j in todo], worker, scheduler, done)
        else:
            n = min(workers or usable_cores(), len(todo))
            threads = max(1, usable_cores() // n)
            run_local([replace(j, threads=threads) for j in todo], worker, n, done)
    ordered = [rows[k] for k in range(len(plan))]
    write_summary(out, ordered)
    return ordered


def command(args) -> int:
    """``tracker batch``: exit code 0 when every recording is ok or skipped, 1 when one failed."""
    configs = expand_configs(args.configs, args.glob)
    total = len(configs)
    count = [0]

    def progress(row: dict) -> None:
        count[0] += 1
        wall = f" ({row['wall_s']:.1f} s)" if isinstance(row.get("wall_s"), float) else ""
        err = f": {row['error']}" if row.get("error") else ""
        print(f"[{count[0]}/{total}] {row['name']}: {row['status']}{wall}{err}", file=sys.stderr)

    if args.scheduler and args.workers is not None:
        log.warning("--workers is ignored with --scheduler (the cluster has its own workers)")
    rows = run_batch(configs, args.out_dir, overrides=args.set, workers=args.workers, scheduler=args.scheduler,
                     force=args.force, images=not args.no_images, on_row=progress)
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    print(f"batch: {counts['ok']} ok, {counts['skipped']} skipped, {counts['error']} failed; "
          f"summary: {Path(args.out_dir) / 'summary.csv'}, {Path(args.out_dir) / 'summary.rrd'}")
    return 1 if counts["error"] else 0
