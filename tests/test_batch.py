"""tracker.run.batch: many recordings on a local process pool or a dask LocalCluster.

The end-to-end tests run 8 small synthetic keypoints-only recordings (30 frames; one with a
corrupt calibration, two with the same name) once on the local pool through the CLI and
once on a dask LocalCluster, then compare. Stand-in workers (module-level, so spawned
processes can import them) test crash isolation without the pipeline.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from argparse import Namespace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.cli import main as cli_main
from tracker.errors import ConfigError, TrackerError
from tracker.io.config import load_config
from tracker.run import batch
from tracker.run.batch import Job, assign_names, empty_row, run_batch, run_local
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

FRAMES = 30
N_REC = 8
BROKEN = 5  # corrupt calibration
DUPLICATE = 7  # same name as recording 0
OVERRIDES = ["output.jpeg_quality=70"]  # exercises --set; the default (offline) tracking runs


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("recs")
    configs = []
    for i in range(N_REC):
        seq = make_sequence(RigSpec(), MotionSpec(frames=FRAMES), pixel_noise_px=0.5, seed=100 + i)
        name = "take0" if i == DUPLICATE else f"take{i}"
        configs.append(write_recording(seq, root / f"rec{i}", images=False, name=name))
    (root / f"rec{BROKEN}" / "calibration.toml").write_text("[cam_1\nname = 'x'\n", encoding="utf-8")
    return configs


def _names() -> list[str]:
    return [f"take{i}" for i in range(N_REC - 1)] + ["take0-2"]


@pytest.fixture(scope="module")
def local_run(recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    t0 = time.perf_counter()
    code = cli_main(["batch", *map(str, recordings), "--out-dir", str(out), "--workers", "2",
                     *[a for o in OVERRIDES for a in ("--set", o)]])
    return out, code, time.perf_counter() - t0


def _rrd_frames(path: Path) -> set[int]:
    """Values of the ``frame`` timeline over the per-frame entities (the run's closing event, logged
    one frame past the end, left out)."""
    from rerun.chunk import RrdReader

    frames: set[int] = set()
    for ch in RrdReader(str(path)).stream().to_chunks():
        if "frame" in ch.timeline_names and ch.entity_path != "/events":
            frames.update(int(v) for v in ch.to_record_batch().column("frame").to_pylist())
    return frames


# ----------------------------------------------------------------------------- end to end, local
def test_local_batch_outputs_and_summary(local_run, recordings):
    out, code, _ = local_run
    assert code == 1  # one recording failed
    rows = batch.read_summary(out / "summary.csv")
    assert [r["name"] for r in rows] == _names()
    assert [r["config"] for r in rows] == [str(p.resolve()) for p in recordings]
    assert list(rows[0]) == list(batch.SUMMARY_COLUMNS)
    for i, r in enumerate(rows):
        if i == BROKEN:
            assert r["status"] == "error"
            assert "calibration.toml" in r["error"] and "\n" not in r["error"]
            assert r["frames"] == "" and r["L"] == ""
            assert not (out / f"{r['name']}.rrd").exists() and not (out / f"{r['name']}.csv").exists()
            continue
        assert r["status"] == "ok", r
        assert r["error"] == "" and r["verdict"].split(" (")[0] in ("consistent", "doubtful", "failed"), r
        assert int(r["frames"]) == FRAMES
        assert 0 <= int(r["frames_flagged"]) <= FRAMES
        L = float(r["L"])
        assert 0.5 < L < 1.5  # the pipeline's accuracy is tested elsewhere; here: a real number came through
        assert float(r["height_cm"]) == pytest.approx(180 * L, abs=0.1)
        assert 0.0 <= float(r["median_residual_m"]) < 0.05
        assert float(r["wall_s"]) > 0
        assert _rrd_frames(out / f"{r['name']}.rrd") == set(range(FRAMES))
        lines = (out / f"{r['name']}.csv").read_text().splitlines()
        assert lines[0].startswith("frame,joint,x,y,z")
        assert len(lines) == 1 + 7 * FRAMES
    # no temporary files left behind
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_summary_rrd_has_a_point_per_recording(local_run):
    from rerun.chunk import RrdReader

    out, _, _ = local_run
    seen: dict[str, int] = {}
    for ch in RrdReader(str(out / "summary.rrd")).stream().to_chunks():
        if "recording" in ch.timeline_names:
            seen[ch.entity_path] = seen.get(ch.entity_path, 0) + ch.num_rows
    assert seen["/batch/frames"] == N_REC - 1  # the failed one has no figures
    assert seen["/batch/L"] == N_REC - 1
    assert seen["/batch/events"] == N_REC
    L = {}
    for ch in RrdReader(str(out / "summary.rrd")).stream().to_chunks():
        if ch.entity_path == "/batch/L" and not ch.is_static:
            rb = ch.to_record_batch()
            L.update(zip(rb.column("recording").to_pylist(), (v[0] for v in rb.column("Scalars:scalars").to_pylist())))
    rows = batch.read_summary(out / "summary.csv")
    assert L == {i: pytest.approx(float(r["L"])) for i, r in enumerate(rows) if r["status"] == "ok"}


def test_rerun_skips_up_to_date_and_redoes_stale(local_run, recordings, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(local_run[0], out)
    before = batch.read_summary(out / "summary.csv")
    rows = run_batch(recordings, out, workers=2, overrides=OVERRIDES)
    status = [r["status"] for r in rows]
    assert status == ["skipped"] * BROKEN + ["error"] + ["skipped"] * (N_REC - BROKEN - 1)
    after = batch.read_summary(out / "summary.csv")
    for b, a in zip(before, after):
        if a["status"] == "skipped":  # the figures of the run that made the outputs, no wall time
            assert {k: a[k] for k in ("frames", "L", "median_residual_m")} == \
                   {k: b[k] for k in ("frames", "L", "median_residual_m")}
            assert a["wall_s"] == ""
    # a keypoint file of take2 changes: only take2 runs again
    kp = sorted((recordings[2].parent / "pose").rglob("*.json"))[3]
    future = time.time_ns() + 5_000_000_000
    os.utime(kp, ns=(future, future))
    rows = run_batch(recordings, out, workers=2, overrides=OVERRIDES)
    assert [r["status"] for r in rows][:4] == ["skipped", "skipped", "ok", "skipped"]
    # other overrides: the outputs are not up to date for them
    job = batch.plan_jobs([recordings[1]], out, overrides=[*OVERRIDES, "tracking.gate_chi2=9.0"])[0]
    assert batch.up_to_date_row(job.job, job.cfg) is None
    # --force: up-to-date ones run again
    rows = run_batch(recordings[:2], out, workers=2, force=True, overrides=OVERRIDES)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    for r in rows:  # a rerun gives the same exports
        if r["status"] == "ok":
            assert (out / f"{r['name']}.csv").read_bytes() == (local_run[0] / f"{r['name']}.csv").read_bytes()


# ----------------------------------------------------------------------------- dask
def test_dask_local_cluster_matches_local_pool(local_run, recordings, tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask[distributed] not installed (tracker[cluster])")
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        rows = run_batch(recordings, out, scheduler=cluster.scheduler_address, overrides=OVERRIDES)
    local_out = local_run[0]
    assert [r["status"] for r in rows] == [r["status"] for r in batch.read_summary(local_out / "summary.csv")]
    assert "calibration.toml" in rows[BROKEN]["error"]
    for r in rows:
        if r["status"] != "ok":
            continue
        assert (out / f"{r['name']}.csv").read_bytes() == (local_out / f"{r['name']}.csv").read_bytes()
        assert _rrd_frames(out / f"{r['name']}.rrd") == set(range(FRAMES))


def test_dask_bad_scheduler_is_a_tracker_error(tmp_path, recordings):
    pytest.importorskip("distributed", reason="dask[distributed] not installed (tracker[cluster])")
    with pytest.raises(ConfigError, match="--scheduler.*cannot connect"):
        batch.run_dask([Job(str(recordings[0]), "x", (), str(tmp_path))], batch.run_job, "tcp://127.0.0.1:1",
                       lambda j, r: None, timeout_s=1.0)


# ----------------------------------------------------------------------------- stand-in workers
def crashing_worker(job: Job) -> dict:
    """Dies (no exception, no cleanup) for names with 'crash', raises for 'raise', else ok."""
    if "crash" in job.name:
        os._exit(7)
    if "raise" in job.name:
        raise RuntimeError("boom\nsecond line")
    row = empty_row(job.config, job.name)
    row.update(status="ok", frames=3, wall_s=0.001, pid=os.getpid())
    return row


def test_local_crash_fails_only_its_recording(tmp_path):
    jobs = [Job(f"/c/{n}.toml", n, (), str(tmp_path)) for n in ("a", "crash", "b", "raise", "c", "d")]
    got = {}
    run_local(jobs, crashing_worker, 2, lambda j, r: got.__setitem__(j.name, r))
    assert set(got) == {j.name for j in jobs}
    assert got["crash"]["status"] == "error" and "worker process died" in got["crash"]["error"]
    assert got["raise"]["error"] == "RuntimeError: boom second line"
    for n in "abcd":
        assert got[n]["status"] == "ok"
    assert len({got[n]["pid"] for n in "abcd"}) <= 3  # lanes are reused (2 lanes, one replaced)


def test_unparseable_config_is_an_error_row(tmp_path):
    cfg = tmp_path / "a.toml"
    cfg.write_text("garbage [", encoding="utf-8")
    rows = run_batch([cfg], tmp_path / "out", workers=1)
    assert rows[0]["status"] == "error" and "invalid TOML" in rows[0]["error"]
    assert rows[0]["name"] == "a"
    assert batch.read_summary(tmp_path / "out" / "summary.csv")[0]["error"] == rows[0]["error"]


# ----------------------------------------------------------------------------- units
def test_assign_names_suffixes_in_order():
    assert assign_names(["a", "b", "a", "a"]) == ["a", "b", "a-2", "a-3"]
    assert assign_names(["a", "a", "a-2"]) == ["a", "a-3", "a-2"]  # a-2 is someone's own name
    assert assign_names(["Rec", "rec"]) == ["Rec", "rec-2"]  # case-insensitive filesystems
    assert assign_names(["summary"]) == ["summary-2"]  # summary.csv / summary.rrd are the batch's


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["a", "A", "a-2", "b", "summary", "b-3"]), max_size=12))
def test_assign_names_unique_and_stable(names):
    out = assign_names(names)
    assert len(out) == len(names)
    assert len({n.casefold() for n in out}) == len(out)
    assert not {n.casefold() for n in out} & set(batch.RESERVED_NAMES)
    for n, o in zip(names, out):
        assert o == n or o.startswith(n + "-")


def test_expand_configs(tmp_path, monkeypatch):
    for n in ("b.toml", "a.toml", "c.txt"):
        (tmp_path / n).write_text("")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "d.toml").write_text("")
    monkeypatch.chdir(tmp_path)
    assert batch.expand_configs(["b.toml"], "**/*.toml") == [Path("b.toml"), Path("a.toml"), Path("sub/d.toml")]
    with pytest.raises(ConfigError, match="--glob.*matches no config"):
        batch.expand_configs([], "*.yaml")
    with pytest.raises(ConfigError, match="give config files"):
        batch.expand_configs([], None)


def test_bad_workers_and_error_messages(tmp_path):
    with pytest.raises(ConfigError, match="--workers: must be an integer >= 1"):
        run_batch([], tmp_path, workers=0)
    assert batch.error_message(TrackerError("bad  thing\nhere", path="f.toml", field="k")) == "f.toml: k: bad thing here"
    assert batch.error_message(ValueError()) == "ValueError"
    assert len(batch.error_message(ValueError("x" * 2000))) == 500


def test_summary_csv_cells():
    row = empty_row("c.toml", "n")
    row.update(frames=3, L=0.97222222, median_residual_m=float("nan"), status="ok")
    text = batch.summary_csv_text([row])
    assert text.splitlines() == [",".join(batch.SUMMARY_COLUMNS), "c.toml,n,3,,0.972222,,,,,,ok,"]


def test_up_to_date_needs_every_output_and_fresh_inputs(recordings, tmp_path):
    p = batch.plan_jobs([recordings[0]], tmp_path)[0]
    job, cfg = p.job, p.cfg
    assert batch.up_to_date_row(job, cfg) is None  # nothing there
    row = empty_row(job.config, job.name)
    row.update(frames=30, L=0.97, status="ok", wall_s=1.5)
    side = {"version": batch.SIDECAR_VERSION, "key": job.key(), "started_ns": time.time_ns(), "row": row}
    job.rrd.write_bytes(b"")
    job.csv.write_bytes(b"")
    assert batch.up_to_date_row(job, cfg) is None  # no sidecar
    job.sidecar.write_text(json.dumps(side))
    got = batch.up_to_date_row(job, cfg)
    assert got is not None and got["status"] == "skipped" and got["frames"] == 30 and got["wall_s"] == ""
    job.sidecar.write_text(json.dumps({**side, "started_ns": 0}))  # every input is newer
    assert batch.up_to_date_row(job, cfg) is None
    job.sidecar.write_text("{not json")
    assert batch.up_to_date_row(job, cfg) is None
    job.sidecar.write_text(json.dumps(side))
    job.csv.unlink()
    assert batch.up_to_date_row(job, cfg) is None


def test_input_paths_cover_the_recording(recordings):
    cfg = load_config(recordings[0], check_files=False)
    paths = set(batch.input_paths(cfg))
    rec = recordings[0].parent
    assert {rec / "recording.toml", rec / "calibration.toml", rec / "reference.npz"} <= paths
    kp = {rec / "pose" / f"{v}_json" for v in cfg.views}
    assert len(kp) == 2 and kp <= paths
    assert batch.latest_mtime_ns([rec / "missing"]) is None
    assert batch.latest_mtime_ns([rec / "pose"]) >= max(f.stat().st_mtime_ns for f in (rec / "pose").rglob("*"))


def test_command_exit_code_zero_when_all_ok(monkeypatch, tmp_path, capsys):
    """command() maps rows to the exit code; run_batch is replaced (no pipeline)."""
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: [{"status": "ok"}, {"status": "skipped"}])
    (tmp_path / "a.toml").write_text("")
    args = Namespace(configs=[str(tmp_path / "a.toml")], glob=None, set=[], out_dir=str(tmp_path), workers=None,
                     scheduler=None, force=False, no_images=True)
    assert batch.command(args) == 0
    assert "1 ok, 1 skipped, 0 failed" in capsys.readouterr().out
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: [{"status": "ok"}, {"status": "error"}])
    assert batch.command(args) == 1


def test_result_figures_uses_the_chosen_candidates():
    from types import SimpleNamespace

    import numpy as np

    cands = [SimpleNamespace(residual=np.array([0.5, 0.001])), SimpleNamespace(residual=np.array([0.003])),
             SimpleNamespace(residual=np.array([0.9]))]
    summary = {"frames": 3, "frames_flagged": 1, "L": 0.97, "height_cm": 174.6,
               "median_arm_error_mm": {"online": 50.0, "final": 20.0}, "verdict": "verdict: doubtful (a, b)"}
    res = SimpleNamespace(summary=summary, candidates=cands, offline_index=np.array([1, 0, -1]),
                          online_index=np.array([0, 0, 0]), smoothed=np.zeros((3, 7, 3)))
    f = batch.result_figures(res)
    assert f == {"frames": 3, "frames_flagged": 1, "L": 0.97, "height_cm": 174.6,
                 "median_residual_m": pytest.approx(0.002), "median_arm_error_mm": 20.0, "verdict": "doubtful (a, b)"}
    res.offline_index, res.smoothed, summary["L"] = None, None, None
    f = batch.result_figures(res)
    assert f["median_residual_m"] == pytest.approx(0.5) and f["median_arm_error_mm"] == 50.0 and f["L"] is None


def test_a_recording_that_tracked_nothing_is_failed_with_its_reason(tmp_path, capsys):
    """Nobody in the primary view: the batch counts it failed, with the one line ``tracker run``
    gives, and exits 1; its outputs stay for review but no sidecar (the next batch reruns it)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=12), pixel_noise_px=0.5, seed=4)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="nobody")
    for f in (cfg.parent / "pose" / "cam0_json").glob("*.json"):
        f.write_text(json.dumps({"version": 1.3, "people": []}), encoding="utf-8")
    out = tmp_path / "out"
    code = cli_main(["batch", str(cfg), "--out-dir", str(out), "--workers", "1"])
    assert code == 1
    row = batch.read_summary(out / "summary.csv")[0]
    assert row["status"] == "error"
    assert row["error"] == (f"no frame of {cfg} could be tracked: cam0: no people in 12 of 12 frames "
                            "(first: cam0.0000.json)")
    assert row["frames"] == "12"
    assert (out / "nobody.rrd").is_file() and (out / "nobody.csv").is_file()
    assert not list(out.glob(".*.partial.*")) and not (out / "nobody.batch.json").exists()
    assert "0 ok, 0 skipped, 1 failed" in capsys.readouterr().out


def test_a_workers_warnings_name_its_recording(tmp_path, capfd):
    """A spawned lane's log lines have the CLI's form and name their recording: lanes share the
    terminal, and the bare 'cam0: no people in 4 of 12 frames' said neither (a new user's sweep)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=12), pixel_noise_px=0.5, seed=4)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="someone")
    for f in sorted((cfg.parent / "pose" / "cam0_json").glob("*.json"))[4:8]:
        f.write_text(json.dumps({"version": 1.3, "people": []}), encoding="utf-8")
    code = cli_main(["batch", str(cfg), "--out-dir", str(tmp_path / "out"), "--workers", "1"])
    assert code == 0
    err = capfd.readouterr().err.splitlines()
    assert "tracker: WARNING: someone: cam0: no people in 4 of 12 frames (first: cam0.0004.json)" in err, err
    assert not [ln for ln in err if ln.startswith("cam0:")], err
