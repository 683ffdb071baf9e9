"""The ``deftrack`` command itself: help, version, lazy imports (what keeps ``--help`` fast)."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from deftrack_cli import __version__
from deftrack_cli.cli.app import app

runner = CliRunner()

HEAVY = ("numpy", "pandas", "scipy", "mcap", "rosbags", "rerun", "pybullet", "numba", "matplotlib", "dask",
         "filterpy", "pyarrow",
         "rich", "pydantic")  # typer's rich help and its pydantic coercion cost ~0.3 s each at --help


def test_help_lists_info() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "info" in result.stdout and "What a log holds" in result.stdout


def test_info_help_shows_shared_read_options() -> None:
    result = runner.invoke(app, ["info", "--help"])
    assert result.exit_code == 0
    for option in ("--json", "--columns", "--units", "--rate", "--wrench-frame", "--pose-topic"):
        assert option in result.stdout


def test_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.stdout.strip() == f"deftrack {__version__}"


def test_no_arguments_prints_usage() -> None:
    result = runner.invoke(app, [])
    assert result.exit_code in (0, 2) and "info" in result.output  # click prints it on stderr


def test_help_imports_no_heavy_module() -> None:
    """Run in a fresh interpreter: importing the app and rendering --help must not pull in numpy & co."""
    code = (
        "import sys\n"
        "from deftrack_cli.cli.app import app\n"
        "try:\n"
        "    app(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print('HEAVY:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    marker = done.stdout.strip().splitlines()[-1]
    assert marker == "HEAVY:", f"imported at --help: {marker.removeprefix('HEAVY:')}"


def test_python_dash_m_entry_point() -> None:
    done = subprocess.run([sys.executable, "-m", "deftrack_cli", "--version"], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == f"deftrack {__version__}"


def test_the_command_collects_garbage_rarely() -> None:
    """Start-up creates ~10^5 long-lived objects: the collector must not walk them at every 700 allocations
    (deftrack_cli.cli.app, imported above, sets the thresholds)."""
    import gc

    assert gc.isenabled() and gc.get_threshold()[0] >= 10_000
