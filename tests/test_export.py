"""Tests of tracker.io.export: CSV / JSON / TRC content, empty cells, Y-up TRC, one time convention,
units and column meanings, determinism, atomicity."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.errors import ConfigError, InputError, MediaError
from tracker.geometry.skeleton import JOINT_NAMES
from tracker.io import export as ex

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"


def track(T: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    joints = rng.uniform(-2, 2, (T, 7, 3))
    joints[1, 5] = np.nan  # LWrist missing in frame 1
    joints[2, [0, 1]] = np.nan  # right wrist and elbow missing in frame 2
    return np.arange(T), joints


def columns(T: int = 4) -> dict:
    return {"branch": ["++++", "+-++", "", "----"][:T], "L": np.array([0.97, np.nan, 0.98, 1.0])[:T],
            "residual": np.array([1e-4, 2e-3, np.nan, 0.0])[:T], "mode": np.array(["chain4"] * T),
            "flags": [(), ("coast",), ("coast", "reinit"), ()][:T], "index": np.array([0, -1, 2, 3])[:T]}


def test_csv_header_and_rows(tmp_path):
    frames, joints = track()
    p = tmp_path / "out.csv"
    ex.export(p, frames, joints, columns=columns(), fps=60, meta={})
    lines = p.read_text().splitlines()
    assert lines[0] == "frame,joint,x,y,z,time_s,branch,L,residual,mode,flags,index"
    rows = list(csv.DictReader(lines))
    assert len(rows) == 4 * 7
    assert [r["joint"] for r in rows[:7]] == list(JOINT_NAMES)
    assert [int(r["frame"]) for r in rows[::7]] == [0, 1, 2, 3]
    r0 = rows[0]
    assert (float(r0["x"]), float(r0["y"]), float(r0["z"])) == pytest.approx(tuple(joints[0, 0]), abs=1e-6)
    assert r0["x"] == "%.6f" % joints[0, 0, 0]
    assert r0["L"] == "0.970000" and r0["residual"] == "0.000100" and r0["index"] == "0"
    missing = rows[1 * 7 + 5]
    assert missing["joint"] == "LWrist" and (missing["x"], missing["y"], missing["z"]) == ("", "", "")
    assert lines[1 * 7 + 5 + 1] == "1,LWrist,,,,0.016666667,+-++,,0.002000,chain4,coast,-1"
    assert [r["time_s"] for r in rows[::7]] == ["0.000000000", "0.016666667", "0.033333333", "0.050000000"]
    assert {r["time_s"] for r in rows[7:14]} == {"0.016666667"}  # repeated on each joint's row
    assert [rows[2 * 7 + j]["x"] for j in range(3)] == ["", "", "%.6f" % joints[2, 2, 0]]
    assert rows[2 * 7]["flags"] == "coast;reinit" and rows[2 * 7]["residual"] == ""
    assert "nan" not in p.read_text().lower()


def test_json_content(tmp_path):
    frames, joints = track()
    p = tmp_path / "out.json"
    ex.export(p, frames, joints, columns=columns(), fps=60,
              meta={"L": 0.9722, "height_cm": 175.0, "proportions": {"forearm_cm": 28.26, "upper_arm_cm": 36.9}})
    d = json.loads(p.read_text())
    m = d["meta"]
    assert m["units"] == "m" and m["frame"] == "world (calibration)" and m["up_axis"] == "+Z"
    assert m["fps"] == 60.0 and m["joint_names"] == list(JOINT_NAMES) and m["height_cm"] == 175.0
    assert m["proportions"]["forearm_cm"] == 28.26
    f1 = d["frames"][1]
    assert f1["frame"] == 1 and f1["time_s"] == pytest.approx(1 / 60)
    assert f1["joints"]["LWrist"] is None
    assert f1["joints"]["RWrist"] == pytest.approx(list(joints[1, 0]), abs=1e-6)
    assert f1["L"] is None and f1["flags"] == ["coast"] and f1["branch"] == "+-++" and f1["index"] == -1
    assert d["frames"][0]["time_s"] == 0.0


def _sigma(T: int = 4) -> np.ndarray:
    """A per-joint column (T, 7): frame t, joint j -> (t + 1) / 1000 + j / 1e5 metres; NaN at frame 1's LWrist."""
    s = (np.arange(T)[:, None] + 1) / 1000 + np.arange(7)[None] / 1e5
    s[1, 5] = np.nan
    return s


def test_per_joint_column_csv_row_carries_its_joints_own_value(tmp_path):
    """A (T, 7) column: each joint's CSV row holds that joint's value (empty for NaN), after the
    per-frame columns in the header's order; the TRC does not change."""
    frames, joints = track()
    p = tmp_path / "out.csv"
    ex.export(p, frames, joints, columns={**columns(), "sigma_m": _sigma()}, fps=60, meta={})
    lines = p.read_text().splitlines()
    assert lines[0] == "frame,joint,x,y,z,time_s,branch,L,residual,mode,flags,index,sigma_m"
    rows = list(csv.DictReader(lines))
    sig = _sigma()
    for r in rows:
        t, j = int(r["frame"]), JOINT_NAMES.index(r["joint"])
        assert r["sigma_m"] == ("" if np.isnan(sig[t, j]) else "%.6f" % sig[t, j])
        assert r["L"] == rows[7 * t]["L"]             # the per-frame ones still repeat
    assert rows[7 + 5]["sigma_m"] == "" and rows[7 + 4]["sigma_m"] == "0.002040"
    assert lines[1 * 7 + 5 + 1] == "1,LWrist,,,,0.016666667,+-++,,0.002000,chain4,coast,-1,"
    trc_a, trc_b = tmp_path / "a.trc", tmp_path / "b.trc"
    ex.export(trc_a, frames, joints, columns={"sigma_m": _sigma()}, fps=60)
    ex.export(trc_b, frames, joints, fps=60)
    assert trc_a.read_text().replace("a.trc", "b.trc") == trc_b.read_text()


def test_per_joint_column_json_is_a_joint_mapping(tmp_path):
    frames, joints = track()
    p = tmp_path / "out.json"
    ex.export(p, frames, joints, columns={**columns(), "sigma_m": _sigma()}, fps=60, meta={})
    d = json.loads(p.read_text())
    sig = _sigma()
    for t, f in enumerate(d["frames"]):
        assert list(f["sigma_m"]) == list(JOINT_NAMES)
        assert f["sigma_m"] == {n: (None if np.isnan(sig[t, j]) else round(float(sig[t, j]), 6))
                                for j, n in enumerate(JOINT_NAMES)}
    assert d["frames"][1]["sigma_m"]["LWrist"] is None and d["frames"][1]["L"] is None
    doc = d["meta"]["columns"]["sigma_m"]
    assert "metres" in doc and "not a measured error" in doc


def test_per_joint_column_must_be_numbers_of_the_right_shape(tmp_path):
    frames, joints = track()
    for bad in (np.zeros((4, 6)), np.zeros((3, 7)), np.full((4, 7), "a"), np.zeros((4, 7, 1))):
        with pytest.raises(InputError, match="column must have shape"):
            ex.export(tmp_path / "x.csv", frames, joints, columns={"sigma_m": bad}, fps=60)


def test_json_meta_states_time_units_and_columns(tmp_path):
    """The JSON's meta says the time convention, the units, and what each known column holds
    (``branch``: the chain solution's sign per inner joint); a caller's unknown column gets none."""
    frames, joints = track()
    p = tmp_path / "out.json"
    ex.export(p, frames, joints, columns=columns(), fps=60, meta={})
    m = json.loads(p.read_text())["meta"]
    assert m["units"] == "m" and m["time_units"] == "s"
    assert m["time"] == ex.TIME_CONVENTION and "frame / fps" in m["time"] and "frame 0 at 0.0 s" in m["time"]
    cols = m["columns"]
    assert set(cols) == {"frame", "joint", "x", "y", "z", "time_s", "joints", "branch", "L", "mode", "flags"}
    assert all("metres" in cols[k] for k in ("x", "y", "z", "joints")) and cols["time_s"].startswith("seconds")
    b = cols["branch"]
    assert "+ the far root" in b and "- the near root" in b and "RElbow, RShoulder, LShoulder, LElbow" in b
    for name in ("units", "time_units", "time", "columns"):
        with pytest.raises(InputError, match="set by the exporter"):
            ex.export(p, frames, joints, fps=60, meta={name: "x"})


def test_branch_doc_matches_the_solver_labels():
    """What BRANCH_DOC says, the solver does: ``+`` is the far root, ``-`` the near one, one
    character per inner joint in chain order (a one-joint open chain: the camera at the origin
    looking along +x, the fixed end 1 m ahead, a 0.5 m bone: roots at 0.5 m and 1.5 m)."""
    from tracker.geometry.chain_inputs import branch_labels
    from tracker.geometry.chain_solver import solve_open_chain

    joints, valid = solve_open_chain(np.array([1.0, 0, 0]), np.zeros((1, 3)), np.array([[1.0, 0, 0]]),
                                     np.array([0.5]), 1.0)
    assert branch_labels(1) == ("+", "-") and valid.all()
    far, near = joints[0, 0], joints[1, 0]
    np.testing.assert_allclose([far[0], near[0]], [1.5, 0.5], atol=1e-12)
    assert "+ the far root, - the near root" in ex.BRANCH_DOC
    assert "``+`` the far root, ``-`` the near root" in " ".join((ex.__doc__ or "").split())


def _times(tmp_path: Path, frames, joints, fps) -> tuple[list[str], list[float], list[str]]:
    """(CSV time_s cells per frame, JSON time_s per frame, TRC Time cells per row) of one export."""
    c, j, t = (tmp_path / f"run.{e}" for e in ("csv", "json", "trc"))
    for p in (c, j, t):
        ex.export(p, frames, joints, columns=None, fps=fps, meta={})
    rows = list(csv.DictReader(c.read_text().splitlines()))
    assert all(len({r["time_s"] for r in rows[k:k + 7]}) == 1 for k in range(0, len(rows), 7))
    csv_t = [r["time_s"] for r in rows[::7]]
    json_t = [fr["time_s"] for fr in json.loads(j.read_text())["frames"]]
    trc_t = [ln.split("\t")[1] for ln in t.read_text().splitlines()[5:]]
    return csv_t, json_t, trc_t


def test_csv_json_trc_give_the_same_time_for_the_same_frame(tmp_path):
    """One run's three exports: frame i at i / fps in each (frame 0 at 0.0 s), the TRC's Frame#
    i + 1. The CSV's %.9f is the JSON's round(t, 9) to the digit (equal floats); the TRC prints
    %.8f (Pose2Sim's format), so it agrees with them to its last digit: within 5e-9 s, the half
    unit of its 8th decimal, plus the JSON's own 9-decimal rounding (5e-10)."""
    frames, joints = track()
    csv_t, json_t, trc_t = _times(tmp_path, frames, joints, 60)
    assert csv_t[0] == "0.000000000" and json_t[0] == 0.0 and trc_t[0] == "0.00000000"  # not 1 / fps
    assert [float(x) for x in csv_t] == json_t == [round(f / 60, 9) for f in frames.tolist()]
    assert trc_t == ["%.8f" % (f / 60) for f in frames.tolist()]
    for a, b in zip(json_t, trc_t):
        assert abs(a - float(b)) <= 5e-9 + 5e-10
    _, frame_no, _ = ex.read_trc(tmp_path / "run.trc")
    assert frame_no.tolist() == (frames + 1).tolist()


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(0, 100_000), min_size=1, max_size=5, unique=True),
       st.sampled_from([23.976, 25, 29.97, 30, 50, 59.94, 60, 100, 120, 240]))
def test_same_time_for_the_same_frame_property(frame_list, fps):
    """Any frame indices (gaps, a late start) and common rates: the same time in all three files."""
    import tempfile

    frames = np.array(sorted(frame_list))
    joints = np.random.default_rng(len(frames)).uniform(-2, 2, (len(frames), 7, 3))
    with tempfile.TemporaryDirectory() as d:
        csv_t, json_t, trc_t = _times(Path(d), frames, joints, fps)
    exact = [f / fps for f in frames.tolist()]
    assert [float(x) for x in csv_t] == json_t
    for e, a, b in zip(exact, json_t, trc_t):   # each is frame / fps to its printed digits
        assert abs(a - e) <= 5e-10 * (1 + 1e-6) and abs(float(b) - e) <= 5e-9 * (1 + 1e-6)


def test_trc_y_up_mapping_and_header(tmp_path):
    frames, joints = track()
    p = tmp_path / "out.trc"
    ex.export(p, frames, joints, fps=60, meta={"up_axis": "+Z"})
    lines = p.read_text().split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\tout.trc"
    assert lines[1] == "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
    assert lines[2] == "60\t60\t4\t7\tm\t60\t0\t4"
    assert lines[3] == "Frame#\tTime\tRWrist\t\t\tRElbow\t\t\tRShoulder\t\t\tLShoulder\t\t\tLElbow\t\t\tLWrist\t\t\tNeck\t\t"
    assert lines[4] == "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, 8))
    names, frame_no, trc = ex.read_trc(p)
    assert names == list(JOINT_NAMES)
    assert frame_no.tolist() == [1, 2, 3, 4]
    world = trc[..., [2, 0, 1]]  # world = (trc_Z, trc_X, trc_Y)
    np.testing.assert_allclose(world, joints, atol=1e-6)
    assert np.isnan(trc[1, 5]).all() and np.isnan(trc[2, :2]).all()
    assert [ln.split("\t")[1] for ln in lines[5:7]] == ["0.00000000", "%.8f" % (1 / 60)]  # frame / fps
    assert all(len(ln.split("\t")) == 2 + 21 for ln in lines[5:-1])  # empty cells keep the columns


def test_trc_header_matches_pose2sim_reference(tmp_path):
    ref = SHARED / "reference" / "triangulated-4cam.trc"
    if not ref.is_file():
        pytest.skip(f"../shared/data/pose2sim-balancing not found: {ref}")
    frames, joints = track()
    p = tmp_path / "out.trc"
    ex.export(p, frames, joints, fps=60, meta={})
    mine = p.read_text().split("\n")
    theirs = ref.read_text().split("\n")
    assert mine[1] == theirs[1]
    assert theirs[2].split("\t")[4] == mine[2].split("\t")[4] == "m"
    assert mine[0].split("\t")[:3] == theirs[0].split("\t")[:3]
    # same layout of the marker-name and axis lines: name, two empty cells per marker; X/Y/Z numbered
    assert theirs[3].startswith("Frame#\tTime\t") and theirs[3].endswith("\t\t")
    assert theirs[3].count("\t\t\t") == int(theirs[2].split("\t")[3]) - 1  # NumMarkers - 1 separators
    assert mine[3].count("\t\t\t") == 6
    assert theirs[4].startswith("\t\tX1\tY1\tZ1\t") and mine[4].startswith("\t\tX1\tY1\tZ1\t")
    # the reader handles the reference: Z-up world from Y-up TRC puts the neck ~1.4-1.6 m up
    names, frame_no, trc = ex.read_trc(ref)
    assert frame_no[0] == 1 and trc.shape == (100, 21, 3)
    neck_world = trc[:, names.index("Neck")][:, [2, 0, 1]]
    assert 1.3 < np.nanmedian(neck_world[:, 2]) < 1.7
    # our own export of the reference arms round-trips exactly through the TRC mapping
    idx = [names.index(n) for n in JOINT_NAMES]
    ours = trc[:, idx][..., [2, 0, 1]]
    ex.export(p, frame_no - 1, ours, fps=60, meta={})
    _, _, back = ex.read_trc(p)
    np.testing.assert_allclose(back, trc[:, idx], atol=1e-6)


def test_trc_other_up_axes(tmp_path):
    frames, joints = track()
    for up, perm_back in (("+Y", [0, 1, 2]), ("+X", [1, 2, 0])):
        p = tmp_path / f"{up[1]}.trc"
        ex.export(p, frames, joints, fps=30, meta={"up_axis": up})
        _, _, trc = ex.read_trc(p)
        np.testing.assert_allclose(trc[..., perm_back], joints, atol=1e-6)


def test_byte_identical_across_runs_and_overwrite(tmp_path):
    frames, joints = track()
    for suffix in (".csv", ".json", ".trc"):
        a, b = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
        ex.export(a, frames, joints, columns=columns() if suffix != ".trc" else None, fps=60, meta={"L": 0.97})
        ex.export(b, frames, joints, columns=columns() if suffix != ".trc" else None, fps=60, meta={"L": 0.97})
        if suffix != ".trc":  # the TRC header names its own file
            assert a.read_bytes() == b.read_bytes()
        first = a.read_bytes()
        ex.export(a, frames, joints, columns=columns() if suffix != ".trc" else None, fps=60, meta={"L": 0.97})
        assert a.read_bytes() == first


def test_atomic_failed_write_leaves_nothing(tmp_path, monkeypatch):
    frames, joints = track()
    p = tmp_path / "out.csv"

    def boom(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ex.os, "replace", boom)
    with pytest.raises(MediaError, match=r"out\.csv: cannot write \(No space left on device\)"):
        ex.export(p, frames, joints, fps=60, meta={})
    assert list(tmp_path.iterdir()) == []  # neither the file nor a temporary
    monkeypatch.undo()
    ex.export(p, frames, joints, fps=60, meta={})
    before = p.read_bytes()
    monkeypatch.setattr(ex.os, "replace", boom)
    with pytest.raises(MediaError):
        ex.export(p, frames, joints * 2, fps=60, meta={})
    assert p.read_bytes() == before  # the previous export is untouched
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.csv"]


def test_bad_meta_leaves_previous_file(tmp_path):
    frames, joints = track()
    p = tmp_path / "out.json"
    ex.export(p, frames, joints, fps=60, meta={})
    before = p.read_bytes()
    with pytest.raises(InputError, match="meta"):
        ex.export(p, frames, joints, fps=60, meta={"thing": object()})
    assert p.read_bytes() == before


def test_file_permissions_follow_umask(tmp_path):
    frames, joints = track()
    p = tmp_path / "out.csv"
    old = os.umask(0o022)
    try:
        ex.export(p, frames, joints, fps=60, meta={})
    finally:
        os.umask(old)
    assert p.stat().st_mode & 0o777 == 0o644


def test_errors_name_file_and_field(tmp_path):
    frames, joints = track()
    with pytest.raises(InputError, match=r"out\.csv: joints: joints must have shape \(4, 7, 3\)"):
        ex.export(tmp_path / "out.csv", frames, joints[:, :6], fps=60, meta={})
    with pytest.raises(InputError, match="frames: frames must be"):
        ex.export(tmp_path / "out.csv", np.array([0.5, 1, 2, 3]), joints, fps=60, meta={})
    with pytest.raises(InputError, match=r"L: column must have shape \(4,\)"):
        ex.export(tmp_path / "out.csv", frames, joints, columns={"L": np.zeros(3)}, fps=60, meta={})
    with pytest.raises(InputError, match="reserved"):
        ex.export(tmp_path / "out.csv", frames, joints, columns={"x": np.zeros(4)}, fps=60, meta={})
    with pytest.raises(InputError, match="fps"):
        ex.export(tmp_path / "out.csv", frames, joints, fps=0, meta={})
    with pytest.raises(ConfigError, match=r"out\.xlsx: extension: unknown export format"):
        ex.export(tmp_path / "out.xlsx", frames, joints, fps=60, meta={})
    with pytest.raises(ConfigError, match="up_axis"):
        ex.export(tmp_path / "out.trc", frames, joints, fps=60, meta={"up_axis": "-Q"})
    with pytest.raises(InputError, match="set by the exporter"):
        ex.export(tmp_path / "out.json", frames, joints, fps=60, meta={"units": "mm"})
    with pytest.raises(MediaError, match="output folder does not exist"):
        ex.export(tmp_path / "no" / "out.csv", frames, joints, fps=60, meta={})
    assert list(tmp_path.iterdir()) == []


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**31 - 1), st.floats(0.0, 0.7))
def test_roundtrip_property(T, seed, p_missing):
    import tempfile

    rng = np.random.default_rng(seed)
    joints = rng.uniform(-5, 5, (T, 7, 3))
    joints[rng.uniform(size=(T, 7)) < p_missing] = np.nan
    frames = np.sort(rng.choice(1000, T, replace=False))
    with tempfile.TemporaryDirectory() as d:
        c, t = Path(d) / "a.csv", Path(d) / "a.trc"
        ex.export(c, frames, joints, fps=25, meta={})
        ex.export(t, frames, joints, fps=25, meta={})
        rows = list(csv.DictReader(c.read_text().splitlines()))
        back = np.array([[float(r[k]) if r[k] else np.nan for k in "xyz"] for r in rows]).reshape(T, 7, 3)
        np.testing.assert_allclose(back, joints, atol=5e-7)
        assert [int(r["frame"]) for r in rows[::7]] == frames.tolist()
        _, fno, trc = ex.read_trc(t)
        np.testing.assert_allclose(trc[..., [2, 0, 1]], joints, atol=5e-7)
        assert fno.tolist() == (frames + 1).tolist()


def test_a_long_name_that_fits_the_filesystem_is_written(tmp_path):
    # 250 bytes: the folder takes it; the temporary file beside it must not be longer than 255
    from tracker.io.export import write_atomic

    path = tmp_path / ("c" * 245 + ".json")
    write_atomic(path, "{}")
    assert path.read_text() == "{}" and [p.name for p in tmp_path.iterdir()] == [path.name]


def test_export_folders_are_checked_before_the_run(tmp_path):
    from tracker.errors import MediaError
    from tracker.run.pipeline import _check_export_paths

    assert _check_export_paths([str(tmp_path / "a.csv")]) == [tmp_path / "a.csv"]
    with pytest.raises(MediaError) as ei:
        _check_export_paths([str(tmp_path / "nope" / "a.json")])
    assert str(ei.value) == f"{tmp_path / 'nope'}: --export: output folder does not exist"


def test_an_export_path_that_is_a_folder_stops_before_the_run(tmp_path, capsys):
    """`--export x.csv` where x.csv is a folder, and the default CSV beside the .rrd being a folder: one
    line before the run (it was found after the whole run, its summary unprinted)."""
    from tracker.cli import main
    from tracker.run.pipeline import _check_export_paths
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    (tmp_path / "x.csv").mkdir()
    with pytest.raises(MediaError) as ei:
        _check_export_paths([str(tmp_path / "x.csv")])
    assert str(ei.value) == f"{tmp_path / 'x.csv'}: --export: is a folder, not a file"
    seq = make_sequence(RigSpec(), MotionSpec(frames=10), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="x")
    assert main(["run", str(cfg), "--out", str(tmp_path / "x.rrd"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"tracker: error: {tmp_path / 'x.csv'}: is a folder"), err
    assert not (tmp_path / "x.rrd").exists()


def test_out_that_is_a_folder_is_one_line(tmp_path):
    """`tracker run CONFIG --out FOLDER`: one line naming the folder and --out, nothing else on stderr
    (the sink's failure was followed by a line of the Rerun SDK's log, in colour codes)."""
    import subprocess
    import sys

    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(), MotionSpec(frames=10), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="x")
    r = subprocess.run([sys.executable, "-m", "tracker", "run", str(cfg), "--out", str(tmp_path), "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1
    assert r.stderr.splitlines() == [f"tracker: error: {tmp_path}: --out: is a folder: --out takes the .rrd file "
                                     "to write"], r.stderr
