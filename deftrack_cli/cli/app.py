"""The ``deftrack`` command: registers one module per command."""

from __future__ import annotations

import gc
import os
from typing import Annotated

# Before numpy loads OpenBLAS: deftrack keeps both cores busy itself (contacts in a forked child, axes and
# side work in threads), and OpenBLAS's own threads only woke up for the small products of the fits, where
# handing the work over cost more than the products (a shared machine made that several times worse).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# A command starts by creating hundreds of thousands of objects that live until it ends (typer, numpy,
# numba's typing registry and cache) and hardly any garbage: at the default thresholds the collector walks
# them again and again (~0.1 s of a short log's `estimate`).  Collecting 30x less often keeps that to a
# few passes; cyclic garbage is still collected (a first run compiling numba's cache: 0.36 GB peak, 0.33 GB
# at the defaults, 0.43 GB with no collections).
gc.set_threshold(20_000, 20, 100)

import typer  # noqa: E402

from deftrack_cli import __version__  # noqa: E402

app = typer.Typer(
    name="deftrack",
    help="Estimate environment stiffness and damping from impedance-control logs, replay the "
    "deformation-tracking control law, segment task phases and view it all in Rerun.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,  # plain click help: rendering it with rich imports ~0.3 s of modules
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"deftrack {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
    debug: Annotated[bool, typer.Option("--debug", help="Show the traceback of an error (also after the command, "
                                                        "or DEFTRACK_DEBUG=1).")] = False,
) -> None:
    from deftrack_cli.cli.common import set_debug

    set_debug(debug)


def _register() -> None:
    from importlib import import_module

    from deftrack_cli.cli.help import command_class

    for name in ("info", "estimate", "segment", "view", "simulate", "batch", "config"):
        module = import_module(f"deftrack_cli.cli.{name}")
        # the command list shows SHORT_HELP whole (click cuts the docstring at 45 characters, mid-phrase);
        # every command's help ends with its EXAMPLES
        app.command(name, cls=command_class(getattr(module, "EXAMPLES", ())),
                    short_help=getattr(module, "SHORT_HELP", None),
                    context_settings={"show_default": True})(getattr(module, name))


_register()


def main() -> None:
    try:
        app()
    finally:
        # The process ends here: move everything to the collector's permanent generation, so that the
        # interpreter's last collections at exit skip the millions of objects numba and a run leave
        # (~0.15 s of every command; outputs are closed and atexit handlers still run).
        gc.freeze()
