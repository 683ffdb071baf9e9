"""Regenerate the README's pictures from the tree: the Fig. 8 figures and screenshots of the Rerun viewer.

    python docs/images/regenerate.py            # writes next to this file, overwriting

* ``fig8_assembly.png``       — ``deftrack view sample_logs/assembly.bag --plot ...`` (the default size)
* ``fig8_press_column.png``   — the press as a paper-column figure: ``--plot-size 3.5x4.4 --time-window 0.5:8``
* ``rerun_assembly.png``, ``rerun_press.png`` — the default Rerun layout of ``deftrack view ... --rrd``,
  shown by the ``rerun`` viewer of rerun-sdk in a virtual X server and captured.

The screenshots need ``Xvfb``, ``xdotool`` and ImageMagick's ``import`` (Debian: ``apt-get install xvfb
xdotool imagemagick mesa-vulkan-drivers``; the viewer renders in software through Vulkan's lavapipe,
its OpenGL path lacks a texture format it needs).  Without them only the figures are made.  The X
server and the viewers this script starts are stopped by their process ids.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SAMPLES = ROOT / "sample_logs"
DISPLAY = ":47"
SCREEN = "1600x1000x24"
VIEWER_PORT = "19876"  # not the default 9876: a viewer someone else runs there would get our data
SETTLE_S = 25.0  # software rendering: the viewer needs a while to load and draw the recording


def deftrack(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "deftrack_cli", *args], check=True, cwd=ROOT)


def figures() -> None:
    deftrack("view", str(SAMPLES / "assembly.bag"), "--plot", str(HERE / "fig8_assembly.png"), "--force")
    deftrack("view", str(SAMPLES / "press.mcap"), "--plot", str(HERE / "fig8_press_column.png"), "--plot-size",
             "3.5x4.4", "--time-window", "0.5:8", "--force")


def screenshots() -> None:
    tools = {name: shutil.which(name) for name in ("Xvfb", "xdotool", "import")}
    viewer = Path(sys.executable).parent / "rerun"
    if not all(tools.values()) or not viewer.exists():
        missing = [name for name, path in tools.items() if path is None] + ([] if viewer.exists() else ["rerun"])
        print(f"no screenshots: {', '.join(missing)} not found")
        return
    import rerun_cli  # the viewer binary itself (the `rerun` script starts it as a child we could not stop)

    binary = Path(rerun_cli.__file__).parent / "rerun"
    with tempfile.TemporaryDirectory(prefix="deftrack-shots-") as tmp:
        runtime = Path(tmp) / "xdg"
        runtime.mkdir(mode=0o700)
        server = subprocess.Popen([str(tools["Xvfb"]), DISPLAY, "-screen", "0", SCREEN, "-extension", "Composite"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(2.0)
            env = {**os.environ, "DISPLAY": DISPLAY, "WGPU_BACKEND": "vulkan", "XDG_RUNTIME_DIR": str(runtime)}
            for name, log in (("assembly", SAMPLES / "assembly.bag"), ("press", SAMPLES / "press.mcap")):
                rrd = Path(tmp) / f"{name}.rrd"
                deftrack("view", str(log), "--rrd", str(rrd))
                shown = subprocess.Popen([str(binary), "--port", VIEWER_PORT, str(rrd)], env=env,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                try:
                    time.sleep(SETTLE_S)
                    # the pointer in a corner while the picture is taken (no tooltip); Xvfb puts it back
                    # when xdotool exits, so `import` runs from inside xdotool
                    subprocess.run([str(tools["xdotool"]), "mousemove", "1599", "999", "sleep", "3", "exec",
                                    "--sync", str(tools["import"]), "-window", "root", str(HERE / f"rerun_{name}.png")],
                                   env=env, check=True)
                finally:
                    shown.terminate()
                    shown.wait(timeout=10)
        finally:
            server.terminate()
            server.wait(timeout=10)


def main() -> None:
    figures()
    screenshots()
    for path in sorted(HERE.glob("*.png")):
        print(f"{path.relative_to(ROOT)}  {path.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
