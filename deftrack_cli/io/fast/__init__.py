"""The compiled fast paths of reading and writing (see README.md here): scanners, codecs, chunk writer.

Nothing here decides anything about a log: every module only does faster what a plain rosbags / mcap
path does, returns the same arrays or bytes, and says so (None, False, an exception) when it cannot,
so that its caller in :mod:`deftrack_cli.io` takes the plain path.  These modules import numpy,
numba and each other, and from the rest of deftrack only :mod:`deftrack_cli.model` and
:mod:`deftrack_cli.progress`.
"""
