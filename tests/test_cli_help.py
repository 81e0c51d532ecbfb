"""Tests of the CLI's own surface (tracker.cli, issue 29): help on every argument, --version, clean --help text,
``tracker demo --no-progress`` and the primary camera line of ``tracker solve``. Nothing here runs the demo."""

from __future__ import annotations

import argparse
import subprocess
import sys
from importlib.metadata import PackageNotFoundError
from pathlib import Path

import pytest

import tracker
from tracker import cli
from tracker.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-table1.toml"


def _parsers() -> dict[str, argparse.ArgumentParser]:
    """The top-level parser ("") and every subcommand's parser, by name."""
    top = cli._build_parser()
    found = {"": top}
    for action in top._actions:
        if isinstance(action, argparse._SubParsersAction):
            found.update(action.choices)
    return found


COMMANDS = sorted(name for name in _parsers() if name)


def test_all_subcommands_found():
    assert {"solve", "run", "demo", "view", "screenshot", "batch", "semireal", "repair"} <= set(COMMANDS)


@pytest.mark.parametrize("name", ["", *COMMANDS])
def test_every_argument_has_help(name):
    parser = _parsers()[name]
    missing = [action.option_strings or action.dest for action in parser._actions
               if not isinstance(action, argparse._HelpAction)
               and not (isinstance(action.help, str) and action.help.strip())]
    assert missing == [], f"tracker {name}: arguments without help: {missing}"


@pytest.mark.parametrize("name", ["", *COMMANDS])
def test_help_has_no_rest_markup(name, capsys):
    argv = [name, "--help"] if name else ["--help"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: tracker")
    assert "``" not in out
    if name:   # the subcommand's help says what it does, the same line as the command list
        assert _parsers()[name].description
        assert _parsers()[name].description in " ".join(out.split())


def test_top_level_description_is_plain():
    assert _parsers()[""].description.startswith("The tracker command line.")


def test_version(capsys, monkeypatch):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"tracker {version('tracker')}\n"

    def not_installed(name):
        raise PackageNotFoundError(name)

    monkeypatch.setattr("importlib.metadata.version", not_installed)
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"tracker {tracker.__version__}\n"


def test_version_subprocess():
    res = subprocess.run([sys.executable, "-m", "tracker", "--version"], capture_output=True, text=True,
                         cwd=ROOT, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("tracker ") and res.stdout.strip().split() == ["tracker", tracker.__version__]


@pytest.fixture
def no_warmup(monkeypatch):
    """The CLI starts the solver warm-up for ``demo``; not needed here."""
    from tracker.run import solver_warmup

    monkeypatch.setattr(solver_warmup, "start", lambda *a, **k: None)


@pytest.mark.parametrize("argv, expected", [(["demo"], False), (["demo", "--no-progress"], True)])
def test_demo_accepts_no_progress(argv, expected, monkeypatch, no_warmup):
    import tracker.run.demo as demo

    seen = []
    monkeypatch.setattr(demo, "command", lambda args: seen.append(args) or 0)
    assert main(argv) == 0
    assert len(seen) == 1 and seen[0].no_progress is expected
    assert cli._build_parser().parse_args(argv).no_progress is expected


class _Stop(Exception):
    pass


@pytest.mark.parametrize("argv, progress", [(["demo"], True), (["demo", "--no-progress"], False)])
def test_demo_no_progress_reaches_the_pipeline(argv, progress, monkeypatch, no_warmup, tmp_path):
    import tracker.run.demo as demo

    calls = {}

    def fake_run_to_files(cfg, **kwargs):
        calls.update(kwargs)
        raise _Stop

    monkeypatch.setattr(demo, "make_demo", lambda *a, **k: tmp_path / "recording.toml")
    monkeypatch.setattr(demo, "load_config", lambda path: object())
    monkeypatch.setattr(demo, "run_to_files", fake_run_to_files)
    with pytest.raises(_Stop):
        main([*argv, "--out", str(tmp_path / "demo.rrd")])
    assert calls["progress"] is progress


def test_primary_label():
    from tracker.run.solve_file import _primary_label

    assert _primary_label("camera") == "primary camera"
    assert _primary_label("cam_01") == "primary camera 'cam_01'"


def test_solve_table_says_camera_once(capsys):
    assert main(["solve", str(PAPER)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert "camera camera" not in first
    assert first.endswith("(primary camera)")


@pytest.mark.parametrize("argv, line", [
    (["demo", "--frames", "3"], "tracker: error: --frames: must be at least 10, got 3"),
    (["demo", "--out", "x.csv"], "tracker: error: --out: must end in .rrd, got 'x.csv'"),
])
def test_demo_option_errors_name_the_option_once(argv, line, no_warmup, capsys):
    """'--frames: --frames must be at least 10' said the option twice (a new user's sweep)."""
    assert main(argv) == 1
    assert capsys.readouterr().err.strip() == line
