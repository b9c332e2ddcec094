"""The README's 3-D still: the default scenario's ``--html`` page, photographed by headless Chromium.

    python examples/html_still.py [OUT.png] [--time S]

The same path as the browser test (tests/test_viz.py): ``qpwbc.viz.write_html`` writes the page,
``tests/browser/snapshot.mjs`` (playwright-core driving Debian's ``chromium``) opens it from
disk, seeks to ``--time`` and takes the screenshot. Prints the page's size, the time to write it
and the time from navigation until the page is ready.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from qpwbc import QPController, load_scenario, single_threaded_blas
from qpwbc.sim import simulate
from qpwbc.spec import DEFAULT_SCENARIO
from qpwbc.viz import write_html

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default=str(ROOT / "docs" / "free_space_reach_3d.png"))
    parser.add_argument("--time", type=float, default=0.4, help="animation time of the still [s]")
    args = parser.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None or shutil.which("node") is None:
        print("needs Debian's chromium and node (see .ci/run)", file=sys.stderr)
        return 2
    single_threaded_blas()
    scn = load_scenario(DEFAULT_SCENARIO)
    log = simulate(scn.robot, QPController(scn.robot, scn.stack, scn.constraints), scn.q0, scn.v0, scn.dt,
                   scn.duration, progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        page = Path(tmp) / "reach.html"
        info = write_html(log, page, scn.robot, scn.stack, title=scn.name)
        plan = Path(tmp) / "plan.json"
        plan.write_text(json.dumps({"times": [args.time], "points": []}))
        proc = subprocess.run(["node", "snapshot.mjs", chromium, str(page), tmp, str(plan)], cwd=ROOT / "tests" / "browser",
                              capture_output=True, text=True, check=True)
        report = json.loads(proc.stdout.strip().splitlines()[-1])
        shutil.copy(report["shots"][0], args.out)
    print(f"{args.out}: page {info['bytes'] / 1e6:.2f} MB, {info['frames']} frames, written in {info['seconds']:.2f} s, "
          f"ready in the browser {report['load_ms'] / 1e3:.2f} s after navigation")
    return 0


if __name__ == "__main__":
    sys.exit(main())
