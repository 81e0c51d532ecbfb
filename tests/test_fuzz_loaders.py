"""Fuzzing every loader and the config with hypothesis.

Contract: a loader either returns a valid result, or raises one ``tracker.errors`` exception
whose message names the file (its ``path`` is set and appears in the message). Any other
exception type, or an error without the file, is a contract violation. Each test counts the
cases it tried and asserts zero violations.

Cases per run (fixed, ``derandomize=True``): config 340 (random bytes 40, mutated values and
keys 200, random overrides 100), TOML calibration 250 (bytes 40, truncations 60, mutated
values 150), OpenCV stereo 140 (bytes 30, truncations 50, mutated 60), OpenPose 300 (bytes 40,
truncations 50, random JSON 100, structured people 80, file-name sets with duplicates 30),
CSV 160 (random text 40, random rows 120), TRC 130 (truncations 50, mutated cells 80), frames
50 (random-bytes videos 15, truncated mp4 15, image folders 20): 1370 cases, about 6 s on
2 cores. Paths include non-ASCII (unicode) folder and file names. A Python warning (e.g. a
numpy overflow) raised inside a loader counts as a violation too.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import warnings
import zlib
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from tracker.errors import TrackerError
from tracker.geometry.camera import Camera
from tracker.io.calibration import load_calibration, load_opencv_stereo, load_toml_calibration, save_opencv_stereo
from tracker.io.config import load_config
from tracker.io.frames import FrameSource
from tracker.io.keypoints import KEYPOINT_NAMES, OpenPoseSequence, load_csv_labels
from tracker.io.reference import load_reference_trc

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large, HealthCheck.filter_too_much])


class Contract:
    """Runs loader calls, counts cases, records violations of the contract."""

    def __init__(self) -> None:
        self.cases = 0
        self.errors = 0
        self.violations: list[str] = []

    def check(self, call: Callable[[], Any], named: Path | str, validate: Callable[[Any], None] | None = None,
              also: tuple[str, ...] = ()) -> None:
        self.cases += 1
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # a numpy RuntimeWarning is a violation too
                result = call()
        except TrackerError as exc:
            self.errors += 1
            msg = str(exc)
            ok_names = (str(named),) + also
            if exc.path is None or exc.path not in msg or not any(n in msg for n in ok_names) or "\n" in msg:
                self.violations.append(f"error without the file: {type(exc).__name__}: {msg!r} (file {named})")
        except Exception as exc:  # noqa: BLE001 - the point of the test: anything else is a violation
            self.violations.append(f"{type(exc).__name__}: {exc!r} (file {named})")
        else:
            if validate is not None:
                try:
                    validate(result)
                except AssertionError as exc:
                    self.violations.append(f"invalid result: {exc} (file {named})")

    def random_bytes(self, target: Path, call: Callable[[], Any], named: Path, validate, *, n: int,
                     max_size: int) -> None:
        """``n`` random byte strings (up to ``max_size``) written to ``target``, each loaded by ``call``
        (seeded by the file name, so each loader draws its own strings, the same every run)."""
        @seed(zlib.crc32(f"bytes:{target.name}".encode()))
        @settings(max_examples=n, **SETTINGS)
        @given(st.binary(max_size=max_size))
        def run(data):
            target.write_bytes(data)
            self.check(call, named, validate)

        run()

    def truncations(self, target: Path, good: bytes, call: Callable[[], Any], named: Path, validate, *,
                    n: int) -> None:
        """``n`` prefixes of the valid file ``good`` written to ``target``, each loaded by ``call``
        (seeded by the file name, like :meth:`random_bytes`)."""
        @seed(zlib.crc32(f"truncations:{target.name}".encode()))
        @settings(max_examples=n, **SETTINGS)
        @given(st.integers(0, len(good)))
        def run(k):
            target.write_bytes(good[:k])
            self.check(call, named, validate)

        run()

    def assert_clean(self, min_cases: int) -> None:
        assert self.cases >= min_cases, f"only {self.cases} cases tried"
        assert self.violations == [], f"{len(self.violations)} of {self.cases} cases broke the contract: " \
                                      + "; ".join(self.violations[:5])


@pytest.fixture
def work():
    d = Path(tempfile.mkdtemp(prefix="fuzz-ünï-"))  # non-ASCII path on purpose
    yield d
    shutil.rmtree(d, ignore_errors=True)


def toml_literal(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_literal(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_literal(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


SCALARS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**18, 10**18),
                    st.sampled_from([0, -1, 1e308, -1e308, 1e-320, 2**63 - 1]), st.text(max_size=6), st.booleans())
VALUES = st.recursive(SCALARS, lambda c: st.one_of(st.lists(c, max_size=4),
                                                   st.dictionaries(st.text("abc", min_size=1, max_size=3), c, max_size=2)),
                      max_leaves=8)
UNICODE_NAME = st.text(st.characters(blacklist_categories=("Cs", "Cc"), blacklist_characters="/\\\x00."),
                       min_size=1, max_size=8)


def _cam(name: str, t=(0.0, 0.0, 0.0)) -> Camera:
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    return Camera(name, K, np.zeros(5), np.eye(3), np.array(t), (640, 480))


CALIB_KEYS = ("name", "size", "matrix", "distortions", "rotation", "translation", "fisheye")
CALIB_GOOD = {"name": "cam_a", "size": [640.0, 480.0], "matrix": [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]],
              "distortions": [0.01, -0.002, 0.0, 0.0], "rotation": [0.1, 0.2, -0.3], "translation": [0.1, 0.0, 3.0],
              "fisheye": False}


def calib_text(tables: dict[str, dict[str, Any]]) -> str:
    out = []
    for name, table in tables.items():
        out.append(f"[{name}]")
        out += [f"{k} = {toml_literal(v)}" for k, v in table.items()]
        out.append("")
    return "\n".join(out)


# ------------------------------------------------------------------------- calibration TOML

def test_fuzz_toml_calibration(work):
    c = Contract()
    p = work / "calib.toml"
    good = calib_text({"cam_01": CALIB_GOOD, "cam_02": {**CALIB_GOOD, "name": "cam_b"}}).encode()

    def valid(cams):
        assert cams and all(isinstance(v, Camera) for v in cams.values())

    @settings(max_examples=150, **SETTINGS)
    @given(st.dictionaries(st.sampled_from(CALIB_KEYS), st.one_of(st.none(), VALUES), min_size=1, max_size=3))
    def mutated(changes):
        table = dict(CALIB_GOOD)
        for k, v in changes.items():
            if v is None:
                table.pop(k, None)
            else:
                table[k] = v
        p.write_text(calib_text({"cam_01": table}), encoding="utf-8")
        c.check(lambda: load_calibration(p), p, valid)

    c.random_bytes(p, lambda: load_toml_calibration(p), p, valid, n=40, max_size=300)
    c.truncations(p, good, lambda: load_toml_calibration(p), p, valid, n=60)
    mutated()
    c.assert_clean(250)


# ------------------------------------------------------------------------- OpenCV stereo

def test_fuzz_opencv_stereo(work):
    c = Contract()
    src = work / "good.yml"
    save_opencv_stereo(src, _cam("l"), _cam("r", (-0.1, 0.0, 0.0)))
    good_yml = src.read_bytes()
    src_xml = work / "good.xml"
    save_opencv_stereo(src_xml, _cam("l"), _cam("r", (-0.1, 0.0, 0.0)))
    good_xml = src_xml.read_bytes()
    numbers = [i for i, ch in enumerate(good_yml.decode()) if ch.isdigit()]

    def valid(cams):
        assert list(cams) == ["left", "right"]

    @settings(max_examples=30, **SETTINGS)
    @given(st.binary(max_size=300), st.sampled_from([".yml", ".xml", ".yaml"]))
    def random_bytes(data, suffix):
        p = work / f"s{suffix}"
        p.write_bytes(data)
        c.check(lambda: load_opencv_stereo(p), p, valid)

    @settings(max_examples=50, **SETTINGS)
    @given(st.floats(0, 1), st.booleans())
    def truncated(frac, xml):
        good = good_xml if xml else good_yml
        p = work / ("t.xml" if xml else "t.yml")
        p.write_bytes(good[: int(frac * len(good))])
        c.check(lambda: load_opencv_stereo(p), p, valid)

    @settings(max_examples=60, **SETTINGS)
    @given(st.sampled_from(numbers), st.sampled_from(["nan", ".inf", "-1e309", "abc", "[", "1e308", "", "0", "'x'"]))
    def mutated(pos, token):
        text = good_yml.decode()
        p = work / "m.yml"
        p.write_text(text[:pos] + token + text[pos + 1:], encoding="utf-8")
        c.check(lambda: load_opencv_stereo(p), p, valid)

    random_bytes()
    truncated()
    mutated()
    c.assert_clean(140)


# ------------------------------------------------------------------------- OpenPose JSON

JSON_VALUES = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(allow_nan=True), st.integers(-10**6, 10**6),
                                     st.text(max_size=4)),
                           lambda c: st.one_of(st.lists(c, max_size=5),
                                               st.dictionaries(st.sampled_from(["people", "pose_keypoints_2d", "x"]), c,
                                                               max_size=3)),
                           max_leaves=12)
KP_NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.integers(-5, 5000),
                       st.sampled_from([0.0, 1e308, -1e308]))


def _valid_record(rec):
    uv, conf = rec
    assert uv.shape == (9, 2) and conf.shape == (9,), (uv.shape, conf.shape)
    assert np.all((conf >= 0) & (conf <= 1)), conf
    seen = np.all(np.isfinite(uv), axis=1)
    assert np.all(conf[~seen] == 0), "unseen joint with a confidence"


def _read_all(folder: Path, model: str = "BODY_25B"):
    seq = OpenPoseSequence(folder, model, 0.3)
    return [seq.read(t) for t in range(len(seq))]


def test_fuzz_openpose(work):
    c = Contract()
    folder = work / "κάμερα_01"
    folder.mkdir()
    f = folder / "cam01.0000.json"
    rng = np.random.default_rng(1)
    good = json.dumps({"version": 1.3, "people": [
        {"person_id": [-1], "pose_keypoints_2d": np.round(rng.uniform(0, 1, 75), 3).tolist()},
        {"person_id": [-1], "pose_keypoints_2d": np.round(rng.uniform(0, 1, 75), 3).tolist()}]}).encode()

    def valid(recs):
        for r in recs:
            _valid_record(r)

    @settings(max_examples=100, **SETTINGS)
    @given(JSON_VALUES)
    def random_json(doc):
        f.write_text(json.dumps(doc), encoding="utf-8")
        c.check(lambda: _read_all(folder), folder, valid)

    @settings(max_examples=80, **SETTINGS)
    @given(st.lists(st.one_of(st.lists(KP_NUMBERS, min_size=75, max_size=75), st.lists(KP_NUMBERS, max_size=80)),
                    max_size=4),
           st.sampled_from(["BODY_25", "BODY_25B", "COCO-18"]))
    def structured(people, model):
        f.write_text(json.dumps({"people": [{"pose_keypoints_2d": p} for p in people]}), encoding="utf-8")
        c.check(lambda: _read_all(folder, model), folder, valid)

    @settings(max_examples=30, **SETTINGS)
    @given(st.lists(st.tuples(UNICODE_NAME, st.integers(0, 12)), min_size=1, max_size=6))
    def names(entries):
        d = Path(tempfile.mkdtemp(dir=work))
        for stem, n in entries:
            try:
                (d / f"{stem}_{n:0{1 + n % 3}d}.json").write_text('{"people": []}', encoding="utf-8")
            except OSError:
                pass  # the file system refuses the name: nothing to test
        c.check(lambda: _read_all(d), d, valid)
        shutil.rmtree(d, ignore_errors=True)

    c.random_bytes(f, lambda: _read_all(folder), folder, valid, n=40, max_size=200)
    c.truncations(f, good, lambda: _read_all(folder), folder, valid, n=50)
    random_json()
    structured()
    names()
    c.assert_clean(300)


# ------------------------------------------------------------------------- CSV labels

CSV_FIELD = st.one_of(st.integers(-3, 20).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                      st.sampled_from(list(KEYPOINT_NAMES) + ["cam_a", "", "nan", "1e400", '"', ",", "\n"]),
                      st.text(max_size=5))


def test_fuzz_csv(work):
    c = Contract()
    p = work / "labels_ü.csv"

    def valid(res):
        uv, conf = res
        for v in uv:
            assert uv[v].ndim == 3 and uv[v].shape[1:] == (9, 2) and conf[v].shape == uv[v].shape[:2]
            seen = np.all(np.isfinite(uv[v]), axis=2)
            assert np.all(conf[v][~seen] == 0) and np.all((conf[v] >= 0) & (conf[v] <= 1))

    @settings(max_examples=40, **SETTINGS)
    @given(st.text(max_size=200))
    def random_text(text):
        p.write_bytes(text.encode("utf-8", "replace"))
        c.check(lambda: load_csv_labels(p), p, valid)

    @settings(max_examples=120, **SETTINGS)
    @given(st.lists(st.lists(CSV_FIELD, min_size=5, max_size=7), max_size=8), st.booleans())
    def rows(body, with_conf):
        header = "frame,view,joint,x,y" + (",confidence" if with_conf else "")
        p.write_text(header + "\n" + "\n".join(",".join(r) for r in body) + "\n", encoding="utf-8")
        c.check(lambda: load_csv_labels(p), p, valid)

    random_text()
    rows()
    c.assert_clean(160)


# ------------------------------------------------------------------------- TRC

def test_fuzz_trc(work):
    c = Contract()
    p = work / "ref_é.trc"
    lines = ["PathFileType\t4\t(X/Y/Z)\tx.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
             "60\t60\t3\t2\tm",
             "Frame#\tTime\tA\t\t\tB\t\t",
             "\t\tX1\tY1\tZ1\tX2\tY2\tZ2"]
    lines += [f"{t + 1}\t{t / 60}\t" + "\t".join(str(0.1 * k + t) for k in range(6)) for t in range(3)]
    good = ("\n".join(lines) + "\n").encode()
    cells = [(i, j) for i in range(len(lines)) for j in range(len(lines[i].split("\t")))]

    def valid(res):
        frames, names, xyz = res
        assert frames.ndim == 1 and xyz.shape == (len(frames), len(names), 3)

    @settings(max_examples=80, **SETTINGS)
    @given(st.sampled_from(cells), st.one_of(st.text(max_size=5), st.floats().map(repr),
                                             st.sampled_from(["", "inf", "nan", "1e400", "mm", "\t"])))
    def mutated(cell, token):
        ls = [ln.split("\t") for ln in lines]
        ls[cell[0]][cell[1]] = token
        p.write_text("\n".join("\t".join(x) for x in ls) + "\n", encoding="utf-8")
        c.check(lambda: load_reference_trc(p), p, valid)

    c.truncations(p, good, lambda: load_reference_trc(p), p, valid, n=50)
    mutated()
    c.assert_clean(130)


# ------------------------------------------------------------------------- frames

def test_fuzz_frames(work):
    c = Contract()
    good = work / "good.mp4"
    vw = cv2.VideoWriter(str(good), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (32, 24))
    for i in range(6):
        vw.write(np.full((24, 32, 3), 20 * i, np.uint8))
    vw.release()
    data = good.read_bytes()

    def read_some(path: Path):
        with FrameSource(path) as src:
            return src.size_wh, [src.read(t) for t in range(min(len(src), 6))] + [src.read(len(src))]

    def valid(res):
        (w, h), frames = res
        assert frames[-1] is None
        for f in frames[:-1]:
            assert f is None or (f.dtype == np.uint8 and f.ndim == 3), type(f)

    @settings(max_examples=15, **SETTINGS)
    @given(st.binary(max_size=400))
    def random_video(blob):
        p = work / "rändom.mp4"
        p.write_bytes(blob)
        c.check(lambda: read_some(p), p, valid)

    @settings(max_examples=15, **SETTINGS)
    @given(st.floats(0, 1))
    def truncated_video(frac):
        p = work / "cut.mp4"
        p.write_bytes(data[: int(frac * len(data))])
        c.check(lambda: read_some(p), p, valid)

    @settings(max_examples=20, **SETTINGS)
    @given(st.lists(st.one_of(st.binary(max_size=60), st.just(b"png")), min_size=0, max_size=4), UNICODE_NAME)
    def image_folder(blobs, dirname):
        d = work / f"imgs_{dirname}"
        try:
            d.mkdir()
        except OSError:
            return
        ok = cv2.imencode(".png", np.zeros((4, 5, 3), np.uint8))[1].tobytes()
        for i, b in enumerate(blobs):
            (d / f"f_{i}.png").write_bytes(ok if b == b"png" else b)
        c.check(lambda: read_some(d), d, valid, also=(str(d),))
        shutil.rmtree(d, ignore_errors=True)

    random_video()
    truncated_video()
    image_folder()
    c.assert_clean(50)


# ------------------------------------------------------------------------- config

CONFIG_KEYS = ["name", "fps", "cameras.calibration", "cameras.primary", "cameras.stereo", "cameras.views",
               "keypoints.format", "keypoints.model", "keypoints.min_confidence", "keypoints.paths", "keypoints.csv",
               "video.paths", "skeleton.forearm_cm", "skeleton.height_min_cm", "experimental.calibrate",
               "measurements.wrists", "measurements.pixel_noise_px", "tracking.mode", "tracking.max_gap_frames",
               "tracking.gate_chi2", "output.jpeg_quality", "reference.path", "reference.axes", "limits", "bogus",
               "tracking.bogus"]


def test_fuzz_config(work):
    c = Contract()
    root = work / "repö"
    (root / "configs").mkdir(parents=True)
    (root / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    from tracker.io.calibration import save_toml_calibration

    save_toml_calibration(root / "calib.toml", [_cam("cam_a"), _cam("cam_b", (-0.2, 0, 0))])
    for v in ("a", "b"):
        (root / f"kp_{v}").mkdir()
    base: dict[str, Any] = {"name": "rec", "fps": 30.0,
                            "cameras": {"calibration": "calib.toml", "primary": "cam_a", "stereo": "cam_b"},
                            "keypoints": {"paths": {"cam_a": "kp_a", "cam_b": "kp_b"}}}
    p = root / "configs" / "rec.toml"
    calib = str(root / "calib.toml")

    def render(data: dict[str, Any]) -> str:
        top = [f"{k} = {toml_literal(v)}" for k, v in data.items() if not isinstance(v, dict)]
        tables = [f"[{k}]\n" + "\n".join(f"{kk} = {toml_literal(vv)}" for kk, vv in v.items())
                  for k, v in data.items() if isinstance(v, dict)]
        return "\n".join(top) + "\n\n" + "\n\n".join(tables) + "\n"

    def valid(cfg):
        assert cfg.fps > 0 and cfg.cameras.primary in cfg.views

    @settings(max_examples=200, **SETTINGS)
    @given(st.dictionaries(st.sampled_from(CONFIG_KEYS), st.one_of(st.none(), VALUES), min_size=1, max_size=3))
    def mutated(changes):
        data = json.loads(json.dumps(base))
        for key, v in changes.items():
            parts = key.split(".")
            node = data
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            if v is None:
                node.pop(parts[-1], None)
            else:
                node[parts[-1]] = v
        p.write_text(render(data), encoding="utf-8")
        c.check(lambda: load_config(p), p, valid, also=(calib,))

    @settings(max_examples=100, **SETTINGS)
    @given(st.lists(st.one_of(st.text(max_size=30),
                              st.tuples(st.sampled_from(CONFIG_KEYS + ["keypoints.paths.cam_a", "limits.x.y", "a.b.c.d"]),
                                        st.one_of(st.text(max_size=10), VALUES.map(toml_literal)))
                              .map(lambda kv: f"{kv[0]}={kv[1]}")), max_size=3))
    def overrides(ovs):
        p.write_text(render(base), encoding="utf-8")
        c.check(lambda: load_config(p, ovs), p, valid, also=(calib,))

    c.random_bytes(p, lambda: load_config(p), p, valid, n=40, max_size=300)
    mutated()
    overrides()
    c.assert_clean(340)
