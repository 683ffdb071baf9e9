"""What a deftrack command loads: run it in a fresh interpreter and list the modules it imported."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence


def modules_loaded_by(args: Sequence[str]) -> set[str]:
    """The top-level packages in ``sys.modules`` after ``deftrack ARGS`` ran (through CliRunner, exit 0)
    in a fresh Python process."""
    code = ("import json, sys\nfrom typer.testing import CliRunner\nfrom deftrack_cli.cli.app import app\n"
            f"result = CliRunner().invoke(app, {list(args)!r})\n"
            "assert result.exit_code == 0, result.output\n"
            "print(json.dumps(sorted({name.partition('.')[0] for name in sys.modules})))\n")
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return set(json.loads(printed))
