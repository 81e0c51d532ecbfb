"""``tracker view``, ``tracker screenshot`` and ``tracker repair``: the bundled Rerun viewer and CLI.

The ``rerun`` binary is the one shipped in the ``rerun_cli`` package (found with
``importlib.util.find_spec``, not ``import rerun``: this module must not import the SDK at
module level; the screenshot driver lives in ``tracker.review.rerun_log``). Every server it starts is
bound to 127.0.0.1. Child processes run in their own process group, which is stopped on
timeout or interrupt (``venv/bin/rerun`` is a wrapper: killing only it would leave the viewer).

- view: the native viewer (needs a display), or ``--web``: ``rerun --bind 127.0.0.1
  --serve-web --web-viewer-port 9090 --port 9876 FILE`` serves the bundled web viewer over HTTP on
  port 9090 and the recording over gRPC on port 9876 (the page fetches it from there): a remote user
  forwards both (:func:`web_serving_text` says how). Piped, rerun's log lines come without colour
  codes (``NO_COLOR=1`` for the child, which rerun's logger honours). ``--uncertain``
  reads the recording's uncertain frames and moves the native viewer's time cursor to the first
  (through its gRPC port, ``rerun_log.goto_frame``; a blueprint cannot set the time cursor). With
  ``--web`` it says where the uncertain frames are and how to reach them: rerun 0.41's web viewer
  cannot be opened at a frame (a URL's ``#when=`` fragment is read only for a server's dataset
  segments, not for a served file or its ``/proxy``).
- screenshot: the real native viewer, headless on Vulkan (Mesa's lavapipe software renderer,
  Debian package ``mesa-vulkan-drivers``), with the file's blueprint, at ``--frame N`` (default
  the last frame), saved as a PNG.
- repair: a file left without footer by a killed run -> ``rerun rrd optimize`` -> checked with
  ``rerun rrd verify`` -> moved into place atomically.
"""

from __future__ import annotations

import contextlib
import glob
import importlib.util
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from tracker.errors import ConfigError, MediaError, TrackerError

log = logging.getLogger(__name__)

RRD_MAGIC = b"RRF2"
VULKAN_ICD_GLOBS = ("/usr/share/vulkan/icd.d/*.json", "/etc/vulkan/icd.d/*.json")
SCREENSHOT_TIMEOUT_S = 90.0
RRD_TOOL_TIMEOUT_S = 300.0
#: ``tracker view --web``: the web viewer's HTTP port and the gRPC port its page loads the recording
#: from (rerun 0.41's defaults for ``--web-viewer-port`` and ``--port``, passed explicitly)
WEB_VIEWER_PORT = 9090
GRPC_PORT = 9876


def rerun_binary() -> Path:
    """Path of the viewer/CLI binary bundled with rerun-sdk (``site-packages/rerun_cli/rerun``)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise TrackerError("the Rerun viewer is not installed (package rerun_cli of rerun-sdk not found)")
    exe = Path(spec.origin).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise TrackerError(f"the Rerun viewer binary is missing or not executable: {exe}")
    return exe


def check_rrd(path: str | Path) -> Path:
    """Return ``path`` if it is a readable .rrd file (magic ``RRF2``), else raise MediaError."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            head = f.read(4)
    except FileNotFoundError:
        raise MediaError("file not found", path=p) from None
    except IsADirectoryError:
        raise MediaError("is a directory, not an .rrd file", path=p) from None
    except OSError as exc:
        raise MediaError(f"cannot read ({exc.strerror})", path=p) from None
    if head != RRD_MAGIC:
        raise MediaError(f"not a Rerun .rrd file (starts with {head!r}, expected {RRD_MAGIC!r})", path=p)
    return p


@contextlib.contextmanager
def _sigterm_raises():
    """While inside, SIGTERM raises SystemExit(143) so ``finally`` blocks stop our child processes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM the child's process group, then SIGKILL it if it is still there after 5 s."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=5)
    except ProcessLookupError:
        return
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            return
        proc.wait(timeout=5)


def _run_tool(argv: list[str], *, timeout_s: float = RRD_TOOL_TIMEOUT_S) -> subprocess.CompletedProcess:
    """Run a headless rerun CLI command in its own process group; output captured."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        with _sigterm_raises():
            out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _stop_group(proc)
        raise MediaError(f"timed out after {timeout_s:.0f} s: {' '.join(argv[1:3])}", path=argv[-1]) from None
    except BaseException:
        _stop_group(proc)
        raise
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _last_line(text: bytes | str, n: int = 2) -> str:
    """The last ``n`` meaningful lines of a rerun tool's output, as one line (INFO logs dropped)."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    lines = [_ANSI.sub("", ln).strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and " INFO " not in ln and " DEBUG " not in ln]
    line = "; ".join(lines[-n:]) if lines else "no output"
    return " ".join(line.split())[:300]


# ----------------------------------------------------------------------------- verify / repair
def verify(path: str | Path) -> tuple[bool, str]:
    """``rerun rrd verify`` (footers checked): (ok, last line of its output)."""
    res = _run_tool([str(rerun_binary()), "rrd", "verify", str(path)])
    return res.returncode == 0, _last_line(res.stderr + res.stdout)


def repair(src: str | Path, dst: str | Path | None = None) -> Path:
    """Rewrite ``src`` (e.g. footerless after SIGKILL) into ``dst`` (default: in place) with a footer.

    The rewrite (``rerun rrd optimize``, which also compacts chunks) goes to a temporary file in
    the destination folder, is checked with ``rerun rrd verify``, then replaces ``dst``.
    Returns ``dst``; raises MediaError if the file cannot be read or the result does not verify.
    """
    src = check_rrd(src)
    dst = Path(dst) if dst is not None else src
    if not dst.parent.is_dir():
        raise MediaError("output folder does not exist", path=dst.parent)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".rrd", dir=dst.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        res = _run_tool([str(rerun_binary()), "rrd", "optimize", "--continue-on-error", str(src), "-o", str(tmp)])
        if res.returncode != 0 or tmp.stat().st_size == 0:
            raise MediaError(f"cannot rewrite the recording: {_last_line(res.stderr)}", path=src)
        ok, msg = verify(tmp)
        if not ok:
            raise MediaError(f"the rewritten recording does not verify: {msg}", path=src)
        try:
            mask = os.umask(0o022)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)
            os.replace(tmp, dst)
        except OSError as exc:
            raise MediaError(f"cannot write ({exc.strerror})", path=dst) from None
    finally:
        tmp.unlink(missing_ok=True)
    log.info("repaired %s -> %s", src, dst)
    return dst


# ----------------------------------------------------------------------------- screenshot
def vulkan_available() -> bool:
    """True if a Vulkan driver manifest (ICD) is installed, or VK_ICD_FILENAMES names one."""
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return True
    return any(glob.glob(g) for g in VULKAN_ICD_GLOBS)


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x800"`` -> (1280, 800); ConfigError otherwise."""
    parts = str(text).lower().split("x")
    try:
        w, h = (int(v) for v in parts)
    except ValueError:
        raise ConfigError(f"size must be WIDTHxHEIGHT, e.g. 1280x800, got {text!r}", field="--size") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise ConfigError(f"size must be between 64 and 8192 pixels per side, got {text!r}", field="--size")
    return w, h


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def screenshot(rrd: str | Path, out: str | Path, *, frame: int | None = None,
               size: tuple[int, int] = (1280, 800), timeout_s: float = SCREENSHOT_TIMEOUT_S) -> int:
    """Render ``rrd`` with the real native viewer, headless (Vulkan), and save a PNG to ``out``.

    frame : value on the ``frame`` timeline to show (None = the last one). size : window
    (width, height) in logical points (the PNG is twice that on the software renderer's
    pixels_per_point = 2). Returns the frame shown. The viewer runs in its own process group,
    stopped when done or after ``timeout_s`` seconds.
    """
    rrd = check_rrd(rrd)
    out = Path(out)
    if not out.parent.is_dir():
        raise MediaError("output folder does not exist", path=out.parent)
    if not vulkan_available():
        raise TrackerError("no Vulkan driver found (/usr/share/vulkan/icd.d/ is empty): the headless viewer "
                           "needs one; on Debian/Ubuntu: apt-get install mesa-vulkan-drivers")
    from tracker.review.rerun_log import capture_screenshot  # the rerun SDK is imported there only

    port = _free_port()
    argv = [str(rerun_binary()), "--bind", "127.0.0.1", "--port", str(port), "--headless", "--renderer", "vulkan",
            "--window-size", f"{size[0]}x{size[1]}", "--hide-welcome-screen", str(rrd)]
    with tempfile.TemporaryFile() as errlog, _sigterm_raises():
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=errlog, start_new_session=True)
        try:
            deadline = time.monotonic() + timeout_s
            try:
                shown = capture_screenshot(f"rerun+http://127.0.0.1:{port}/proxy", out, frame=frame,
                                           deadline_s=deadline)
            except MediaError:
                if proc.poll() is not None:  # the viewer died: its log says why
                    errlog.seek(0)
                    raise MediaError(f"the viewer exited with code {proc.returncode}: {_last_line(errlog.read())}",
                                     path=rrd) from None
                raise
        finally:
            _stop_group(proc)
    if not out.is_file() or out.stat().st_size == 0:
        raise MediaError("the viewer wrote no screenshot", path=out)
    return shown


# ----------------------------------------------------------------------------- view
def view_argv(file: str | Path, *, web: bool, port: int | None = None) -> list[str]:
    """Command line of ``tracker view``: native viewer, or the web viewer served on 127.0.0.1 only.
    port : the native viewer's gRPC port (to drive it, e.g. to a frame); None = its default."""
    exe = str(rerun_binary())
    if web:
        return [exe, "--bind", "127.0.0.1", "--serve-web", "--web-viewer-port", str(WEB_VIEWER_PORT),
                "--port", str(GRPC_PORT), str(file)]
    if port is not None:
        return [exe, "--bind", "127.0.0.1", "--port", str(int(port)), str(file)]
    return [exe, "--bind", "127.0.0.1", str(file)]


def viewer_env(stream=None) -> dict[str, str] | None:
    """The viewer's environment: ours plus ``NO_COLOR=1`` when ``stream`` (default stderr, where
    rerun logs) is not a terminal, so piped or redirected log lines carry no ANSI colour codes
    (rerun 0.41 colours them even when piped, and honours NO_COLOR); None = inherit ours as is."""
    stream = sys.stderr if stream is None else stream
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):   # closed or not a file
        tty = False
    if tty or os.environ.get("NO_COLOR"):
        return None
    return {**os.environ, "NO_COLOR": "1"}


def web_serving_text(http_port: int = WEB_VIEWER_PORT, grpc_port: int = GRPC_PORT) -> str:
    """What ``tracker view --web`` says: the page to open, and the two ports a user on another
    machine must forward (the page is served on ``http_port``; it loads the recording from the gRPC
    server on ``grpc_port``, so forwarding only the page shows an empty viewer)."""
    page = f"http://127.0.0.1:{http_port}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc_port}%2Fproxy"
    return (f"serving the web viewer on http://127.0.0.1:{http_port} (Ctrl-C to stop): open {page}; "
            f"from another machine, forward both ports first: ssh -L {http_port}:127.0.0.1:{http_port} "
            f"-L {grpc_port}:127.0.0.1:{grpc_port} HOST")


def uncertain_frames(path: Path) -> list[int]:
    """The recording's uncertain frames (``plots/uncertain``), in order; [] with a warning saying
    why there is none."""
    from tracker.review.rerun_log import read_uncertain_frames  # the rerun SDK is imported there only

    frames = read_uncertain_frames(path)
    if frames is None:
        log.warning("%s has no uncertain-frame series (plots/uncertain; an offline run writes it): "
                    "opening at the start", path)
        return []
    if not frames:
        log.warning("%s: no uncertain frames: opening at the start", path)
        return []
    log.info("%s: %d uncertain frames; opening at the first, frame %d", path, len(frames), frames[0])
    return list(frames)


def _ranges_text(frames: list[int], most: int = 8) -> str:
    """``[3, 4, 6, 7, 8]`` -> ``"3-4, 6-8"`` (at most ``most`` runs, then ``...``)."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    text = [str(a) if a == b else f"{a}-{b}" for a, b in runs[:most]]
    return ", ".join(text) + (", ..." if len(runs) > most else "")


def web_uncertain_hint(path: Path, frames: list[int]) -> str:
    """What to do in the web viewer to reach the uncertain frames: rerun 0.41 cannot open a
    served file at a frame (a URL's ``#when=`` fragment is read only for a server's dataset
    segments, and the time panel's blueprint has no cursor position)."""
    n = len(frames)
    return (f"{path.name}: {n} uncertain frame{'s' if n != 1 else ''} ({_ranges_text(frames)}); the web viewer "
            f"opens at the start (rerun 0.41 cannot open a file at a frame): pause it and drag the time "
            f"panel's cursor to frame {frames[0]} on the 'frame' timeline, or run 'tracker view {path} "
            f"--uncertain' where there is a display (the native viewer opens there), or "
            f"'tracker screenshot {path} OUT.png --frame {frames[0]}'")


def _run_at_frame(argv: list[str], port: int, frame: int, *, timeout_s: float = SCREENSHOT_TIMEOUT_S) -> int:
    """Run an interactive native viewer (``argv`` listening on ``port``) and move it to ``frame``
    once it has loaded; if that fails, say so and leave the viewer as it is."""
    from tracker.review.rerun_log import goto_frame

    proc = subprocess.Popen(argv, env=viewer_env())
    try:
        with _sigterm_raises():
            try:
                goto_frame(f"rerun+http://127.0.0.1:{port}/proxy", frame, deadline_s=time.monotonic() + timeout_s)
            except MediaError as exc:
                if proc.poll() is not None:
                    return proc.returncode
                log.warning("could not move the viewer to frame %d: %s", frame, exc)
            return proc.wait()
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """Terminate a viewer still running (kill it after 5 s) and reap it."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _run_foreground(argv: list[str], env: dict[str, str] | None = None) -> int:
    """Run an interactive viewer in our process group (Ctrl-C reaches it); stop it if we are stopped.
    env : the child's environment (None: ours)."""
    proc = subprocess.Popen(argv, env=env)
    try:
        with _sigterm_raises():
            return proc.wait()
    finally:
        _stop(proc)


# ----------------------------------------------------------------------------- CLI handlers
def view_command(args) -> int:
    """``tracker view FILE [--web] [--uncertain]``."""
    path = check_rrd(args.file)
    web = bool(getattr(args, "web", False))
    if not web and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise TrackerError("no display (DISPLAY/WAYLAND_DISPLAY unset): use 'tracker view --web FILE' "
                           "or 'tracker screenshot FILE OUT.png'")
    frames = uncertain_frames(path) if getattr(args, "uncertain", False) else []
    frame = frames[0] if frames else None
    if web:
        notice = logging.getLogger("tracker.notice")   # shown by the CLI (run.progress.NOTICE_LOGGER)
        notice.info("%s", web_serving_text())
        if frames:
            log.warning("%s", web_uncertain_hint(path, frames))
    if frame is not None and not web:
        port = _free_port()
        return _run_at_frame(view_argv(path, web=False, port=port), port, frame)
    return _run_foreground(view_argv(path, web=web), env=viewer_env())


def screenshot_command(args) -> int:
    """``tracker screenshot FILE OUT [--frame N] [--size WxH]``."""
    size = parse_size(getattr(args, "size", "1280x800") or "1280x800")
    screenshot(args.file, args.out, frame=getattr(args, "frame", None), size=size)
    return 0


def repair_command(args) -> int:
    """``tracker repair FILE [-o OUT]``: says the file written and how to open it."""
    dst = repair(args.file, getattr(args, "out", None))
    print(f"repaired: {dst}  (open with: tracker view {dst})")
    return 0
