"""What the benchmarks share: the shared recording's paths, the machine line, rounding, and aniposelib.

aniposelib runs only in its own interpreter (``/tmp/anipose-venv/bin/python``, through
``benchmarks/triangulation_aniposelib.py`` and .npz files): the product never imports it.
:func:`run_aniposelib` makes that venv when it is missing (``python3 -m venv /tmp/anipose-venv &&
/tmp/anipose-venv/bin/pip install aniposelib``) unless ``TRACKER_BENCH_NO_VENV=1``; when it cannot,
it returns a string saying why, and the benchmarks skip the aniposelib columns with that note.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"
REAL_CONFIG = ROOT / "configs" / "pose2sim-balancing.toml"
ANIPOSE_VENV = Path("/tmp/anipose-venv")
ANIPOSE_PY = ANIPOSE_VENV / "bin" / "python"
#: triangulate_optim's input rows (RWrist .. LWrist = skeleton joints 0-5) and its limb constraints
LIMB_ROWS = [0, 1, 2, 3, 4, 5]
LIMBS = [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]


def machine() -> str:
    """The CPU model (``lscpu``'s "Model name"), or ``platform.processor()``."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def round_floats(d, digits: int = 3):
    """Every float in nested dicts / lists rounded to ``digits``, keys starting with "_" dropped (for the JSON line)."""
    if isinstance(d, dict):
        return {k: round_floats(v, digits) for k, v in d.items() if not str(k).startswith("_")}
    if isinstance(d, list):
        return [round_floats(v, digits) for v in d]
    if isinstance(d, float):
        return round(d, digits)
    return d


def _ensure_venv() -> str | None:
    """None when the aniposelib interpreter exists (made here if missing), else why not."""
    if ANIPOSE_PY.is_file():
        return None
    how = f"python3 -m venv {ANIPOSE_VENV} && {ANIPOSE_VENV}/bin/pip install aniposelib"
    if os.environ.get("TRACKER_BENCH_NO_VENV") == "1":
        return f"skipped: {ANIPOSE_PY} not found ({how})"
    try:
        subprocess.run(["python3", "-m", "venv", str(ANIPOSE_VENV)], check=True, capture_output=True, timeout=300)
        subprocess.run([str(ANIPOSE_VENV / "bin" / "pip"), "install", "-q", "aniposelib"], check=True,
                       capture_output=True, timeout=1800)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"skipped: could not make {ANIPOSE_VENV} ({how}): {exc}"
    return None if ANIPOSE_PY.is_file() else f"skipped: {ANIPOSE_PY} not found ({how})"


def run_aniposelib(jobs: list[tuple[Path, list[str], np.ndarray, list[tuple[int, int]]]]) -> list[dict] | str:
    """aniposelib's ``triangulate`` and ``triangulate_optim`` (limb constraints) for several calibrations.

    jobs : (calibration TOML, camera names (C,), uv (C, T, 6, 2) raw pixels of RWrist .. LWrist
        (NaN = unseen), pairs [(a, b), ...] of camera indices) per job.
    Returns per job a dict ``tri_p``, ``optim_p`` (T, 6, 3) world metres per pair p and ``times``
    (P, 2) seconds, from one subprocess in the aniposelib venv; or a string saying why not.
    """
    why = _ensure_venv()
    if why:
        return why
    with tempfile.TemporaryDirectory() as tmp:
        args, outs = [], []
        for k, (calib, names, uv, pairs) in enumerate(jobs):
            src, dst = Path(tmp) / f"in{k}.npz", Path(tmp) / f"out{k}.npz"
            np.savez(src, uv=uv, names=np.array(names), pairs=np.array(pairs), constraints=np.array(LIMBS))
            args += [str(calib), str(src), str(dst)]
            outs.append(dst)
        proc = subprocess.run([str(ANIPOSE_PY), str(ROOT / "benchmarks" / "triangulation_aniposelib.py"), *args],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            lines = proc.stderr.strip().splitlines()
            return "failed: " + (lines[-1] if lines else f"exit code {proc.returncode}")
        result = []
        for dst in outs:
            with np.load(dst) as z:
                result.append({k: z[k] for k in z.files})
        return result


def best_time(fn, repeat: int = 3) -> float:
    """The shortest wall time of ``repeat`` calls of ``fn()``, seconds (the least disturbed by the
    machine's other jobs)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def fmt(v, spec: str) -> str:
    """A figure for a markdown table: ``format(v, spec)``, or "-" when it is missing or not finite."""
    return "-" if v is None or not np.isfinite(v) else format(v, spec)


def markdown_asked(argv: list[str], markdown) -> bool:
    """``--markdown FILE`` in argv: print ``markdown(the JSON line saved in FILE)`` and return True."""
    if "--markdown" not in argv:
        return False
    logging.basicConfig(level=logging.ERROR)
    print(markdown(json.loads(Path(argv[argv.index("--markdown") + 1]).read_text())))
    return True


def exit_on_help(doc: str | None, argv: list[str] | None = None) -> None:
    """Print the script's docstring and exit when -h or --help is given (the scripts without argparse
    would otherwise start their whole run)."""
    import sys
    if {"-h", "--help"} & set(sys.argv[1:] if argv is None else argv):
        print((doc or "").strip())
        sys.exit(0)
