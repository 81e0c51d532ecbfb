"""The README stays a user's page and true to the code: its length, its install line, and the demo
figures it quotes, which must be the ones `tracker demo` prints."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def test_readme_is_a_users_page_of_at_most_about_1500_words():
    words = len(re.findall(r"\S+", README))
    assert words <= 1500, f"README.md has {words} words; the method and the lab notebook go to docs/"


def test_readme_install_line_and_ci_use_the_same_pinned_sets():
    ci = (REPO / ".ci" / "run").read_text()
    line = next(ln for ln in README.splitlines() if ln.startswith("python3 -m venv .venv"))
    for pinned in ("-c constraints.txt", "--no-deps -r constraints-detect.txt"):
        assert pinned in line and pinned in ci, pinned
    assert "python -m pytest" in README and ".venv/bin/python -m pytest" in ci


def test_readme_links_resolve():
    for target in re.findall(r"\]\(([^)#]+)\)", README):
        if "://" not in target:
            assert (REPO / target).exists(), target


def test_readme_demo_figures_are_the_ones_the_demo_prints(tmp_path):
    """The demo row of the README's figures table against a real `tracker demo` (about 20 s)."""
    r = subprocess.run([sys.executable, "-m", "tracker", "demo", "--out", str(tmp_path / "demo.rrd"), "--no-progress"],
                       capture_output=True, text=True, cwd=REPO, timeout=600)
    assert r.returncode == 0, r.stderr
    head = re.search(r"final track: elbows/shoulders (\d+\.\d) mm median, (\d+\.\d) mm 90th percentile", r.stdout)
    online = re.search(r"for comparison, elbows/shoulders vs reference: online (\d+\.\d) mm median", r.stdout)
    assert head and online, r.stdout
    row = next(ln for ln in README.splitlines() if ln.startswith("| `tracker demo`") and " mm" in ln)
    want = f"final {head[1]} mm (90th percentile {head[2]} mm); online {online[1]} mm"
    assert want in row, (want, row)


def test_the_code_map_names_every_module():
    """docs/architecture.md's code map (linked from the README) names every module of the packages
    it maps, so that a module added or folded away cannot leave it stale."""
    arch = (REPO / "docs" / "architecture.md").read_text()
    missing = [p.relative_to(REPO).as_posix() for p in sorted((REPO / "tracker").glob("*/*.py"))
               if p.name != "__init__.py" and f"`{p.name}`" not in arch]
    assert not missing, f"docs/architecture.md's code map does not name {missing}"
