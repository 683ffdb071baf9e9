"""``deftrack config``: print the effective configuration as TOML."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from deftrack_cli.cli.common import user_errors


@user_errors
def config(
    config_file: Annotated[Path | None, typer.Option("--config", help="TOML configuration file.")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="Configuration preset (default, paper).")] = None,
) -> None:
    """Print the effective configuration (default preset, then --preset, then --config) as TOML."""
    from deftrack_cli.config import effective_toml

    typer.echo(effective_toml(config_file, preset), nl=False)
