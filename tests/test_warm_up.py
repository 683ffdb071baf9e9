"""The background warm-up covers every compiled specialisation ``estimate`` uses.

``estimate`` loads numba's cache in a thread while the log is read (analysis.warm_up).  If the
analysis then calls a compiled function with other array types (a writable copy where the warm-up
used a read-only Stream view, a strided column where it used a contiguous one), numba compiles a
new specialisation in the middle of the run (~15 s for the filter on a fresh install).  Checked
in a fresh interpreter: the other tests compile other specialisations in this one.
"""

from __future__ import annotations

import json
import subprocess
import sys

SCRIPT = """
import json, pathlib, tempfile
from deftrack_cli import contact, control, timeline
from deftrack_cli.analysis import estimate_run, warm_up
from deftrack_cli.config import load_config
from deftrack_cli.io import read_run, write_run
from deftrack_cli.observer import kernel
from deftrack_cli.synthetic import SyntheticSpec, generate

modules = (contact, timeline, control, kernel)

def specialisations():
    return {f"{m.__name__}.{name}": len(obj.signatures) for m in modules for name, obj in vars(m).items()
            if hasattr(obj, "signatures") and getattr(obj, "__module__", "") == m.__name__}

with tempfile.TemporaryDirectory() as folder:
    run = read_run(write_run(generate(SyntheticSpec(seed=0, duration_s=4.0)), pathlib.Path(folder) / "r.mcap", "mcap"))
    warm_up()
    before = specialisations()
    estimate_run(run, load_config())
    after = specialisations()
print(json.dumps({"filter": after["deftrack_cli.observer.kernel.run_axis_streams"],
                  "new": {k: [before[k], v] for k, v in after.items() if v != before[k]}}))
"""


def test_estimate_compiles_nothing_after_the_warm_up() -> None:
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True, timeout=600)
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["new"] == {}, seen["new"]
    assert seen["filter"] == 1  # thinned first pass and full last pass: one specialisation of the filter
