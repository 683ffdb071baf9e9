"""``deftrack config``: print the effective configuration as TOML."""

from __future__ import annotations

import typer

from deftrack_cli.cli.common import ConfigFile, Preset, user_errors

SHORT_HELP = "The effective configuration as TOML."
EXAMPLES = (
    ("the defaults, to start a configuration file of your own", "deftrack config > my.toml"),
    ("the paper's noise values", "deftrack config --preset paper"),
    ("what a run with your file uses (unknown keys are refused)", "deftrack config --config my.toml"),
)


@user_errors
def config(
    config_file: ConfigFile = None,
    preset: Preset = None,
) -> None:
    """Print the effective configuration (default preset, then --preset, then --config) as TOML."""
    from deftrack_cli.config import effective_toml

    typer.echo(effective_toml(config_file, preset), nl=False)
