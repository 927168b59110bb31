"""The typed errors: what the CLI catches as one line, and the messages they build."""

from __future__ import annotations

from pathlib import Path

import pytest

from toolkit.core.errors import (
    ConfigError,
    DatasetError,
    DiskFullError,
    MapdiagError,
    ScanError,
    TrainingError,
)


@pytest.mark.parametrize("kind", [ConfigError, DatasetError, TrainingError])
def test_every_user_error_is_a_mapdiag_error(kind: type[Exception]) -> None:
    with pytest.raises(MapdiagError, match="^bad thing$"):
        raise kind("bad thing")


def test_a_scan_error_names_its_file_then_the_reason() -> None:
    err = ScanError("/data/09/000042.bin", "empty scan (0 points)")
    assert isinstance(err, ValueError)
    assert err.path == Path("/data/09/000042.bin") and err.reason == "empty scan (0 points)"
    assert str(err) == "/data/09/000042.bin: empty scan (0 points)"


def test_a_full_disk_is_an_os_error_whose_text_is_the_message_alone() -> None:
    err = DiskFullError(Path("/out/stack.npy"))
    assert isinstance(err, OSError) and err.errno is None
    assert err.filename == "/out/stack.npy" and err.path == Path("/out/stack.npy")
    # OSError's own "[Errno ...] ..." formatting would garble the CLI's one line.
    assert str(err) == "/out/stack.npy: no space left on device"
    assert str(DiskFullError("/q/x", "disk quota exceeded")) == "/q/x: disk quota exceeded"
