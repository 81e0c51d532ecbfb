"""Tests of `tracker solve` (tracker.io.chain_file, tracker.run.solve_file): the paper reproduction and one-line
errors."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tracker.cli import main
from tracker.errors import ConfigError
from tracker.io.chain_file import load_problem
from tracker.run.solve_file import solve_problem

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-table1.toml"
TRUTH_CM = np.array([[10.6163, -6.6217, 621.5219], [22.0245, -0.3894, 654.9588],
                     [68.2245, -0.3894, 654.9588], [92.6618, -17.1078, 675.2153]])


def _run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_paper_json_reproduces_table1(capsys):
    rc, out, err = _run(["solve", str(PAPER), "--json"], capsys)
    assert rc == 0 and err == ""
    doc = json.loads(out)
    assert set(doc) == {"branches_examined", "solutions"}
    assert doc["branches_examined"] == 16
    sols = doc["solutions"]
    assert all(set(s) == {"branch", "L", "height_cm", "residual", "plausible", "reasons", "joints"} for s in sols)
    good = [s for s in sols if s["plausible"]]
    assert len(good) == 1
    s = good[0]
    assert s["branch"] == "++++" and s["reasons"] == []
    assert abs(s["L"] - 175 / 180) < 1e-4
    assert abs(s["height_cm"] - 175.0) < 0.018
    assert s["residual"] < 1e-9
    assert list(s["joints"]) == ["RElbow", "RShoulder", "LShoulder", "LElbow"]
    P = np.array(list(s["joints"].values()))
    err_cm = np.linalg.norm(P - TRUTH_CM, axis=1)
    assert err_cm.mean() < 0.002  # the 4-decimal pixels allow ~1e-4 cm


def test_paper_plain_table(capsys):
    rc, out, _ = _run(["solve", str(PAPER)], capsys)
    assert rc == 0
    assert "16 branches examined, 1 root(s), 1 plausible" in out
    assert "++++" in out and "175.000" in out and "mean error to the truth: 0.000" in out


def test_subprocess_exit_codes(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "tracker", "solve", str(PAPER), "--json"],
                        capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["branches_examined"] == 16
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.read_text().replace("min_cm = 150.0", "min_cm = 210.0"))
    res = subprocess.run([sys.executable, "-m", "tracker", "solve", str(bad)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and f"{bad}: height:" in res.stderr


def _variant(tmp_path, edit, name="case.toml"):
    text = PAPER.read_text()
    p = tmp_path / name
    p.write_text(edit(text))
    return p


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("min_cm = 150.0\nmax_cm = 200.0", "min_cm = 200.0\nmax_cm = 150.0"), "height"),
    (lambda t: t.replace("min_cm = 150.0\nmax_cm = 200.0", "min_cm = 150.0\nmax_cm = 150.0"), "height"),
    (lambda t: t.replace("forearm_cm = 28.26", "forearm_cm = -28.26"), "proportions.forearm_cm"),
    (lambda t: t.replace("RElbow = [203.2393, 151.0104]", "RElbow = [nan, 151.0104]"), "pixels.RElbow[0]"),
    (lambda t: t.replace("RShoulder = [214.1267, 144.3912]\n", ""), "pixels.RShoulder"),
    (lambda t: t.replace("LWrist = [103.2781, -30.4861, 696.7372]", ""), "ends.LWrist"),
    (lambda t: t.replace("[height]", "[height\n"), ""),
    (lambda t: t.replace('units = "cm"', 'units = "inch"'), "units"),
    (lambda t: t.replace("s = 658.0", "s = -658.0"), "camera.s"),
    (lambda t: t.replace("grid = 200 ", "grid = 1 "), "solver.grid"),
    (lambda t: t + "\n[limits]\nelbow_max = 3\n", "limits.elbow_max"),
    (lambda t: t.replace('"LElbow", "LWrist"]', '"LWrist"]'), "chain.joints"),
    (lambda t: t.replace("RElbow = [203.2393, 151.0104]",
                         "RElbow = { camera = \"left\", px = [203.2393, 151.0104] }"), "pixels.RElbow.camera"),
])
def test_bad_files_give_one_line_naming_the_field(tmp_path, capsys, edit, field):
    path = _variant(tmp_path, edit)
    rc, out, err = _run(["solve", str(path)], capsys)
    assert rc == 1 and out == ""
    assert err.count("\n") == 1
    assert err.startswith(f"tracker: error: {path}: {field}"), err


def _json_case(tmp_path, mutate):
    data = tomllib.loads(PAPER.read_text())
    del data["truth"]
    mutate(data)
    p = tmp_path / "case.json"
    p.write_text(json.dumps(data))
    return p


def test_json_file_and_direct_rays(tmp_path, capsys):
    prob = load_problem(PAPER)

    def use_rays(d):
        d["rays"] = {"RElbow": {"origin": [0.0, 0.0, 0.0], "direction": prob.directions[0].tolist()}}
        del d["pixels"]["RElbow"]

    p = _json_case(tmp_path, use_rays)
    rc, out, _ = _run(["solve", str(p), "--json"], capsys)
    assert rc == 0
    sols = json.loads(out)["solutions"]
    assert sum(s["plausible"] for s in sols) == 1

    def zero_ray(d):
        use_rays(d)
        d["rays"]["RElbow"]["direction"] = [0.0, 0.0, 0.0]

    rc, _, err = _run(["solve", str(_json_case(tmp_path, zero_ray))], capsys)
    assert rc == 1 and "case.json: rays.RElbow.direction: is a zero vector" in err

    def long_ray(d):
        use_rays(d)
        d["rays"]["RElbow"]["direction"] = [0.0, 0.0, 2.0]

    rc, _, err = _run(["solve", str(_json_case(tmp_path, long_ray))], capsys)
    assert rc == 1 and "rays.RElbow.direction: must be a unit vector" in err
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    rc, _, err = _run(["solve", str(bad)], capsys)
    assert rc == 1 and "broken.json: malformed JSON" in err
    rc, _, err = _run(["solve", str(tmp_path / "missing.toml")], capsys)
    assert rc == 1 and "missing.toml: file not found" in err


def test_krt_camera_in_metres_two_views(tmp_path):
    """The same chain in metres, with K/R/t cameras and the left joints seen by a second camera."""
    prob = load_problem(PAPER)
    _, sols = solve_problem(prob)
    truth_m = sols[0].joints
    K = [[658.0, 0.0, 192.0], [0.0, -658.0, 144.0], [0.0, 0.0, 1.0]]
    th = 0.3
    R = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    C = np.array([1.5, 0.1, 0.2])
    t = -R @ C
    from tracker.geometry.camera import Camera

    right = Camera("right", np.array(K), np.zeros(5), R, t, (384, 288))
    px_l = right.project(truth_m[2:])
    text = f"""
units = "m"
primary_camera = "main"
[cameras.main]
matrix = {K}
rotation = [0.0, 0.0, 0.0]
translation = [0.0, 0.0, 0.0]
size = [384, 288]
[cameras.right]
matrix = {K}
rotation = {R.tolist()}
translation = {t.tolist()}
size = [384, 288]
[ends]
RWrist = [0.0, -0.2, 6.0]
LWrist = [1.032781, -0.304861, 6.967372]
[pixels]
RElbow = [203.2393, 151.0104]
RShoulder = [214.1267, 144.3912]
LShoulder = {{ camera = "right", px = {px_l[0].tolist()} }}
LElbow = {{ camera = "right", px = {px_l[1].tolist()} }}
"""
    p = tmp_path / "two.toml"
    p.write_text(text)
    prob2 = load_problem(p)
    assert prob2.unit_m == 1.0 and set(prob2.cameras) == {"main", "right"}
    np.testing.assert_allclose(prob2.origins[2], C, atol=1e-12)
    _, sols2 = solve_problem(prob2)
    best = min(sols2, key=lambda s: np.abs(s.joints - truth_m).max())
    assert np.abs(best.joints - truth_m).max() < 1e-9
    assert best.plausible
    with pytest.raises(ConfigError, match="two.toml: cameras.right: camera right rotation is not a rotation matrix"):
        p.write_text(text.replace(f"rotation = {R.tolist()}", "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]"))
        load_problem(p)


def test_a_closed_output_pipe_stops_quietly():
    """``tracker solve FILE | head`` once head has gone: no traceback, the shell's 141 (128 + SIGPIPE)."""
    import os

    r, w = os.pipe()
    os.close(r)                                   # the reader is gone before the first write
    try:
        p = subprocess.run([sys.executable, "-m", "tracker", "solve", str(ROOT / "configs" / "paper-table1.toml")],
                           stdout=w, stderr=subprocess.PIPE, cwd=ROOT, timeout=300)
    finally:
        os.close(w)
    assert p.returncode == 141 and p.stderr == b"", p.stderr.decode()
