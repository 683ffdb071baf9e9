"""The commands' library calls: read a log, analyse it, write the outputs, show them, and return the text.

One module per command (``estimate``, ``segment``, ``view``, ``batch``, ``simulate``, ``info``); the CLI
(:mod:`deftrack_cli.cli`) only parses options, calls one of these and prints what it returns, and
scripts and notebooks call the same functions.  Below them: :mod:`deftrack_cli.analysis` (pure
composition for one run), :mod:`deftrack_cli.viz` (sinks that render a result), :mod:`deftrack_cli.sim`
(the closed loop) and :mod:`deftrack_cli.io`.
"""
