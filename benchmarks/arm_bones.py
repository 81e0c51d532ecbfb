"""Primary mode with and without the measured arm bones and the joints' own stereo depths, in one run.

``benchmarks/shoulder_width.py``'s comparison with other columns: before = ``experimental.arm_bones``
and ``experimental.joint_depths`` false (the state before, the shoulder width on), after = both on
(the defaults; ``tracker.measure.arm_bones``, ``tracker.measure.joint_stereo``). The 12 ordered real
pairs of the shared recording and the 12 semi-real rigs: per recording (c), (e), (c)/(e), L and the
final track's forearm and upper arm beside the reference's.

Run: PYTHONPATH=. .venv/bin/python benchmarks/arm_bones.py [--keep DIR] [--pairs a+b,...] [--rigs 0,1,...]
     [--markdown] [--from FILE]   (about 10 min on a quiet machine)
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import shoulder_width  # noqa: E402

BEFORE = {"arm_bones": False, "joint_depths": False}
AFTER = {"arm_bones": True, "joint_depths": True}

if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    shoulder_width.main(sys.argv[1:], BEFORE, AFTER)
