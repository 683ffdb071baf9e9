"""The io tests' files are small, and small files are read without the compiled paths
(``COMPILED_FROM_*``): the modules that pin the compiled paths take them on any file with
``pytestmark = pytest.mark.usefixtures("compiled_paths")``."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from deftrack_cli.io.fast import batches, codec


@pytest.fixture
def compiled_paths(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every file and topic, however small, through the compiled scanners and decoder."""
    monkeypatch.setattr(batches, "COMPILED_FROM_BYTES", 0)
    monkeypatch.setattr(codec, "COMPILED_FROM_MESSAGES", 0)
    yield
