"""Thin command-line layer: one module per command, each a few lines calling one library function."""
