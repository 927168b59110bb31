"""The top-down picture of a world."""

from __future__ import annotations

from tests.fixtures.sim import Tiny


class TestOutputs:
    def test_png_is_written(self, tiny: Tiny) -> None:
        data = (tiny.root / "sim" / "world.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
