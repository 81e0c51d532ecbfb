"""The chain solver's numba kernels made ready in the background while the recording opens
(and the triangulation's, ``tracker.geometry.triangulation_kernels``, with them).

numba compiles the kernels on their first call and caches them on disk
(``tracker/geometry/__pycache__/*.nbi, *.nbc``). On a fresh install that first call takes
about 20 s; with the cache, loading them takes a few tenths of a second. :func:`start` starts a
daemon thread that makes one small solve call, so the kernels are loaded while this process goes
on reading and opening the recording (and, for ``tracker demo``, writing it); :func:`wait` joins
it before the first real solve. When numba's cache does not hold the solver's entry kernels
for the current sources, the thread first runs ``python -m tracker.run.solver_warmup``, a helper
process that compiles them (and so writes the cache), and then loads them. If the run has to wait
0.3 s for a compilation, the user is told, as a notice (:data:`MESSAGE`, with how long it takes),
then every :data:`PROGRESS_EVERY_S` seconds how long it has waited, and when it is done. Nothing is
said when the cache is warm, or when a run stops on bad input before its first solve.

Why the compilation runs in a process and not in the thread: numba's compiler is mostly Python,
so a compiling thread and the main thread share one interpreter lock and slow each other down
(benchmarks/README.md, Pipeline, "First run").

One warm-up per process; calling :func:`start` again does nothing. A helper still running when
this process exits is stopped.
"""

from __future__ import annotations

import atexit
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from tracker.run.progress import notice

log = logging.getLogger(__name__)

MESSAGE = "compiling the chain solver (first run only; 20-60 s on 2 cores, measured by benchmarks/first_run.py) ..."
#: while the run waits on the compilation, a line at least this often (seconds), so it never looks hung
PROGRESS_EVERY_S = 4.0

_lock = threading.Lock()
_state: "_Warmup | None" = None


class _Warmup:
    def __init__(self, compile_first: bool, announce_after_s: float) -> None:
        self.compile_first = compile_first   # the cache lacked the kernels: a helper compiles them
        self.announce_after_s = float(announce_after_s)
        self.proc: subprocess.Popen | None = None
        self.joined = False
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, name="solver-warmup", daemon=True)

    def _run(self) -> None:
        try:
            if self.compile_first:
                self.proc = _spawn()
                if self.proc is not None and self.proc.wait() != 0:
                    log.debug("solver warm-up helper exited with %s; compiling here", self.proc.returncode)
            from tracker.geometry.chain_solver import solve_chain

            warm_solve(solve_chain)   # loads the kernels from the cache (or compiles them here)
        except Exception:  # noqa: BLE001 - the real solve reports any error; the warm-up only prepares
            log.debug("solver warm-up failed", exc_info=True)
        finally:
            self.done.set()


def warm_solve(solve_chain, batch: bool = False) -> None:
    """A small solve of a 4-joint chain, one frame, serial, and with ``batch`` two in the parallel
    batch kernel (only in the helper process: its threads are not started in this one before the
    streaming pass forks its worker; here the first batch call loads it from the cache): the kernels
    the streaming pass and the offline pass call, and the rest of theirs (:func:`warm_candidates`, ...)."""
    d = np.array([[0.3, 0.1, 1.0], [0.1, 0.2, 1.0], [-0.1, 0.2, 1.0], [-0.3, 0.1, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    solve_chain(np.array([0.4, 0.0, 2.0]), np.array([-0.4, 0.0, 2.0]), np.zeros((4, 3)), d,
                np.array([0.28, 0.37, 0.24, 0.24, 0.37]), (0.8, 1.2), parallel=False)
    if batch:   # the batch kernel too: the offline pass's proportion search solves many frames at once
        solve_chain(np.tile([0.4, 0.0, 2.0], (2, 1)), np.tile([-0.4, 0.0, 2.0], (2, 1)), np.zeros((2, 4, 3)),
                    np.stack([d, d]), np.array([0.28, 0.37, 0.24, 0.24, 0.37]), (0.8, 1.2), parallel=True)
    warm_proportions()
    warm_candidates()
    warm_triangulation()
    warm_hand_detection()
    warm_track_fit()


#: the warm-up's skeleton (7, 3) world metres: both arms out in front of the cameras at 2 m
_POSE = np.array([[-0.35, 0.4, 2.0], [-0.3, 0.2, 2.0], [-0.2, 0.0, 2.0], [0.2, 0.0, 2.0], [0.3, 0.2, 2.0],
                  [0.35, 0.4, 2.0], [0.0, 0.0, 2.0]])


def _camera_pair(baseline_m: float, k1: float = 0.0) -> list:
    """Two parallel 640 x 480 cameras (f = 800 px, radial distortion ``k1``) ``baseline_m`` apart."""
    from tracker.geometry.camera import Camera

    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    dist = np.array([k1, 0.0, 0.0, 0.0, 0.0])
    return [Camera("a", K, dist, np.eye(3), np.zeros(3), (640, 480)),
            Camera("b", K, dist, np.eye(3), np.array([-baseline_m, 0.0, 0.0]), (640, 480))]


def warm_candidates() -> None:
    """The kernels every frame's candidates and online update call besides the solve: the open chain
    (``chain_open``), the plausibility angles (``plausibility_kernel``) and the bone projection
    (``tracker.choose.bone_gn_kernel``)."""
    from tracker.choose.online_refine import project_bones
    from tracker.geometry.chain_solver import solve_open_chain
    from tracker.geometry.plausibility import pose_angles

    d = np.array([[0.3, 0.1, 1.0], [0.1, 0.2, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    solve_open_chain(np.array([0.4, 0.0, 2.0]), np.zeros((2, 3)), d, np.array([0.28, 0.37]), 1.0)
    pose_angles(_POSE[None], np.array([0.0, 0.0, 1.0]))
    project_bones(_POSE, np.eye(21) * 1e-3, np.full(6, 0.3), 0.01)


def warm_triangulation() -> None:
    """One two-view triangulation with distorted cameras: the compiled DLT and Levenberg-Marquardt
    (``tracker.geometry.triangulation_kernels``) that every frame's hand and eye depths call."""
    from tracker.geometry.triangulation import triangulate

    cams = _camera_pair(0.12, k1=0.01)
    X = np.array([[0.1, 0.05, 2.0]])
    triangulate(cams, np.stack([c.project(X) for c in cams]))


def warm_proportions() -> None:
    """The proportion search's agreement costs (``tracker.choose.agreement_kernel``), which the
    offline pass's calibration calls."""
    from tracker.choose.agreement_kernel import nearest_costs

    Lc = np.array([[0.9, 1.0], [0.95, np.nan]])
    ok = np.isfinite(Lc)
    nearest_costs(np.log(np.where(ok, Lc, 1.0)), ok, np.log(np.array([0.9, 1.0])), 0.01, 9.0)


def warm_track_fit() -> None:
    """A two-frame refinement and a four-frame sequence fit: the track estimator's banded solver
    (``tracker.choose.banded_lm``) that the offline pass calls."""
    from tracker.choose.refine import refine_frames
    from tracker.choose.sequence_fit import fit_sequence
    from tracker.choose.track_fit import FitSettings

    cams = _camera_pair(0.3)
    track = np.stack([_POSE + 0.01 * t for t in range(4)])
    uv = np.stack([np.stack([c.project(X) for c in cams]) for X in track])     # (4, 2, 7, 2)
    bones = np.full(5, 0.3)
    refine_frames(track[:2] + 0.01, cams, uv[:2], 2.0, bones, 0.02, prior_mean=track[:2],
                  prior_cov=np.broadcast_to(np.eye(3) * 1e-4, (7, 3, 3)).copy())
    fit_sequence(track + 0.01, np.ones(4, bool), cams, uv,
                 FitSettings(pixel_std_px=2.0, bone_m=np.full(6, 0.3), bone_std_m=0.02, accel_std_m=0.01))


def warm_hand_detection() -> None:
    """One hand detection on a small image with a skin-coloured patch: the search mask's compiled loop
    (``tracker.measure.detector_kernels``) that hands mode calls on every frame."""
    from tracker.measure.detectors import detect_hand

    img = np.zeros((120, 160, 3), np.uint8)
    img[40:70, 60:90] = (90, 130, 200)
    detect_hand(img, np.array([70.0, 60.0]), np.array([40.0, 40.0]))


def entry_kernels() -> tuple:
    """The numba dispatchers a solve call enters (their callees are compiled with them), the
    triangulation's (:func:`warm_triangulation`) and the track estimator's (:func:`warm_track_fit`)."""
    from tracker.choose.agreement_kernel import nearest_costs
    from tracker.choose.banded_lm import band_normal_equations, band_solve, band_width
    from tracker.choose.bone_gn_kernel import bone_gn
    from tracker.geometry.chain_grid import _solve_parallel, _solve_serial
    from tracker.geometry.chain_inputs import _check_numeric
    from tracker.geometry.chain_open import open_chain_kernel
    from tracker.geometry.plausibility_kernel import pose_terms
    from tracker.geometry.triangulation_kernels import dlt_centred, refine_points
    from tracker.measure.detector_kernels import search_keep

    return (_solve_serial, _check_numeric, open_chain_kernel, pose_terms, bone_gn, refine_points, dlt_centred,
            search_keep, band_solve, band_normal_equations, band_width, _solve_parallel, nearest_costs)


def cache_is_warm(kernels: tuple | None = None) -> bool:
    """Whether numba's on-disk cache holds every entry kernel for the current source files (its
    index exists and matches the source's stamp); False when it cannot be told."""
    try:
        kernels = entry_kernels() if kernels is None else kernels
        return all(bool(k._cache._cache_file._load_index()) for k in kernels)
    except Exception:  # noqa: BLE001 - numba's cache internals: unknown means "compile"
        log.debug("cannot read numba's cache index", exc_info=True)
        return False


def _spawn() -> subprocess.Popen | None:
    root = str(Path(__file__).resolve().parents[2])   # the folder holding the tracker package
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        return subprocess.Popen([sys.executable, "-m", "tracker.run.solver_warmup"], env=env,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        log.debug("cannot start the solver warm-up process", exc_info=True)
        return None


def _stop_helper() -> None:
    st = _state
    if st is not None and st.proc is not None and st.proc.poll() is None:
        st.proc.terminate()


def start(*, announce_after_s: float = 0.3) -> None:
    """Start making the solver ready in a background thread (once per process); :func:`wait` says
    :data:`MESSAGE` (a notice) once it has waited ``announce_after_s`` seconds on a compilation."""
    global _state
    with _lock:
        if _state is not None:
            return
        _state = _Warmup(not cache_is_warm(), announce_after_s)
        if _state.compile_first:
            atexit.register(_stop_helper)
        _state.thread.start()


def wait() -> float:
    """Join the warm-up, if one was started; returns the seconds waited on a compilation, else 0.
    Told here, where the run would otherwise sit silent (module docstring: what the user reads)."""
    st = _state
    if st is None or st.joined:
        return 0.0
    st.joined = True
    t0 = time.perf_counter()
    told, next_line = False, 0.0
    while not st.done.wait(0.05):
        waited = time.perf_counter() - t0
        if st.compile_first and not told and waited >= st.announce_after_s:
            notice(MESSAGE)
            told, next_line = True, waited + PROGRESS_EVERY_S
        elif told and waited >= next_line:
            notice(f"compiling the chain solver: {waited:.0f} s so far ...")
            next_line += PROGRESS_EVERY_S
    waited = time.perf_counter() - t0
    if told:
        notice(f"chain solver compiled ({waited:.0f} s waited; cached for the next runs)")
    return waited if st.compile_first else 0.0


if __name__ == "__main__":   # the helper: compile (and so cache) the kernels, then exit
    from tracker.geometry.chain_solver import solve_chain

    warm_solve(solve_chain, batch=True)
