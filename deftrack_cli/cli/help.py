"""How a command's ``--help`` reads: usage with plain argument names, then the options, then examples.

Each command module declares ``EXAMPLES``: pairs of (what it does, the command line), run on the
bundled sample logs; :class:`ExamplesCommand` prints them after the options, verbatim.  Only typer
and the standard library are imported here (``--help`` stays instant).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from typer.core import TyperCommand

Example = tuple[str, str]  # (what it shows, the command line)

_BRACED = re.compile(r"\{([A-Z_]+)\}")


class ExamplesCommand(TyperCommand):
    """A typer command whose help ends with its examples and whose usage says ``LOG``, not ``{LOG}``."""

    examples: Sequence[Example] = ()

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        # typer marks required arguments as {NAME}; the convention (git, ripgrep, man pages) is NAME
        return [_BRACED.sub(r"\1", piece) for piece in super().collect_usage_pieces(ctx)]

    def format_options(self, ctx: Any, formatter: Any) -> None:
        arguments, options = [], []
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                # the argument's name says what it is; typer's type tag (<path>, <list[str]>) adds nothing
                arguments.append((record[0].split(" <")[0], record[1]))
            else:
                options.append(record)
        for title, records in (("Arguments", arguments), ("Options", options)):
            if records:
                with formatter.section(title):
                    formatter.write_dl(records)

    def format_epilog(self, ctx: Any, formatter: Any) -> None:
        super().format_epilog(ctx, formatter)
        if not self.examples:
            return
        with formatter.section("Examples"):
            indent = " " * formatter.current_indent
            for number, (what, line) in enumerate(self.examples):
                if number:
                    formatter.write("\n")
                formatter.write(f"{indent}# {what}\n{indent}{line}\n")


def command_class(examples: Sequence[Example]) -> type[ExamplesCommand]:
    """An :class:`ExamplesCommand` subclass that prints ``examples``."""
    return type("ExamplesCommand", (ExamplesCommand,), {"examples": tuple(examples)})
