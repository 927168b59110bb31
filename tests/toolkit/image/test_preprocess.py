"""The preprocess output as a run folder: fresh after any change of its inputs, never a mix of
settings, nothing left behind by a killed run (on a copy of two sessions of the tiny world)."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import ConfigError, DatasetError
from toolkit.image.bev import BEVConfig
from toolkit.image.preprocess import PreprocessConfig, open_stacks, preprocess
from toolkit.image.stacks import build_stack

MAP, LIVE = "2012-01-22", "2012-03-31"


@pytest.fixture()
def world(tiny_world: Path, tmp_path: Path) -> Path:
    """The map session linked, the live session and the ground truth copied (to be changed)."""
    root = tmp_path / "world"
    root.mkdir()
    (root / MAP).symlink_to(tiny_world / MAP)
    (root / "sim").symlink_to(tiny_world / "sim")
    shutil.copytree(tiny_world / LIVE, root / LIVE)
    shutil.copytree(tiny_world / "ground_truth", root / "ground_truth")
    return root


def run(world: Path, out: Path, **config: object) -> object:
    return preprocess(
        world,
        out,
        PreprocessConfig(**config),
        sessions=[MAP, LIVE],
        progress=False,  # type: ignore[arg-type]
    )


def shift_ground_truth(world: Path, date: str, dx: float) -> None:
    path = world / "ground_truth" / f"groundtruth_{date}.csv"
    rows = [line.split(",") for line in path.read_text().splitlines()]
    for row in rows:
        row[1] = repr(float(row[1]) + dx)
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")


class TestFreshness:
    def test_changed_ground_truth_rebuilds_the_stack(self, world: Path, tmp_path: Path) -> None:
        """Regression: preprocess said "up to date, skipped" after the ground-truth poses
        changed (its freshness check compared stamps and total size only)."""
        out = tmp_path / "stacks"
        before = run(world, out).stacks[LIVE].xy.copy()  # type: ignore[attr-defined]
        shift_ground_truth(world, LIVE, 5.0)  # NCLT x is north: the stack's x moves by +5 m
        after = run(world, out).stacks[LIVE].xy  # type: ignore[attr-defined]
        np.testing.assert_allclose(after[:, 0] - before[:, 0], 5.0, atol=1e-6)
        np.testing.assert_allclose(open_stacks(out).stacks[LIVE].xy, after)

    def test_a_fixed_scan_is_added_back(self, world: Path, tmp_path: Path) -> None:
        """Regression: a scan skipped as unreadable stayed out for good once fixed (here its
        object-id file: the scan file itself, stamp and size, never changed)."""
        out = tmp_path / "stacks"
        n = len(list((world / LIVE / "velodyne_sync").iterdir()))
        ids = sorted((world / LIVE / "sim_object_ids").iterdir())[4]
        good = ids.read_bytes()
        ids.write_bytes(good[:400])
        broken = run(world, out).stacks[LIVE]  # type: ignore[attr-defined]
        assert len(broken) == n - 1 and len(broken.meta["skipped"]) == 1
        ids.write_bytes(good)
        fixed = run(world, out).stacks[LIVE]  # type: ignore[attr-defined]
        assert len(fixed) == n and fixed.meta["skipped"] == []

    def test_unchanged_inputs_write_nothing(self, world: Path, tmp_path: Path) -> None:
        out = tmp_path / "stacks"
        run(world, out)
        stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
        run(world, out)
        assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == stamps


class TestSettings:
    def test_other_settings_into_the_same_folder_are_refused(
        self, world: Path, tmp_path: Path
    ) -> None:
        """Regression: preprocessing with other settings into a folder silently rebuilt part
        of it, so two runs left 0.3 m and 0.6 m stacks under one config.json."""
        out = tmp_path / "stacks"
        run(world, out)
        with pytest.raises(ConfigError, match=r"stacks: holds a preprocess output of a "
                           r"different configuration \(bev.resolution_m 0.6 there, 0.3 asked\); "
                           "pass --overwrite"):  # fmt: skip
            run(world, out, resolution_m=0.3)
        assert open_stacks(out).bev == BEVConfig(size=128, resolution_m=0.6, height_offset_m=0.5)
        replaced = preprocess(world, out, PreprocessConfig(resolution_m=0.3), sessions=[MAP, LIVE],
                              overwrite=True, progress=False)  # fmt: skip
        assert {s.bev.resolution_m for s in replaced.stacks.values()} == {0.3}  # type: ignore[union-attr]

    def test_a_stack_rewritten_with_other_settings_makes_the_folder_mixed(
        self, world: Path, tmp_path: Path
    ) -> None:
        """Regression: a folder holding one stack at 0.3 m beside others at 0.6 m (what two
        concurrent runs left) was opened as if it were all 0.6 m."""
        from toolkit.datasets import open_session

        out = tmp_path / "stacks"
        run(world, out)
        bev = BEVConfig(size=128, resolution_m=0.3, height_offset_m=0.5)
        build_stack(open_session("nclt", world, LIVE), out / LIVE, bev, overwrite=True,
                    progress=False)  # fmt: skip
        with pytest.raises(DatasetError, match=f"{out / LIVE}: not the stack {out} was made with "
                           r"\(bev.resolution_m 0.6 in config.json, 0.3 here\)"):  # fmt: skip
            open_stacks(out)

    def test_concurrent_runs_with_other_settings_never_mix(
        self, world: Path, tmp_path: Path
    ) -> None:
        """Regression: two `mapdiag preprocess` runs at once with different settings could end
        with a folder of mixed stacks; the lock makes one wait and then refuse."""
        out = tmp_path / "stacks"
        cmd = [sys.executable, "-m", "diagnosis.cli", "-q", "preprocess", str(world), "--out",
               str(out), "--sessions", MAP, LIVE, "--no-progress"]  # fmt: skip
        procs = [
            subprocess.Popen([*cmd, "--resolution-m", r], stderr=subprocess.PIPE, text=True)
            for r in ("0.6", "0.3")
        ]
        results = [(p.wait(), p.stderr.read()) for p in procs]  # type: ignore[union-attr]
        assert sorted(rc for rc, _ in results) == [0, 2]
        winner = ("0.6", "0.3")[[rc for rc, _ in results].index(0)]
        refused = next(err for rc, err in results if rc == 2)
        assert "holds a preprocess output of a different configuration" in refused
        assert {s.bev.resolution_m for s in open_stacks(out).stacks.values()} == {float(winner)}  # type: ignore[union-attr]


class TestInterruptions:
    def test_killed_run_leaves_no_temp_files_and_reads_as_incomplete(
        self, world: Path, tmp_path: Path
    ) -> None:
        """Regression: a killed preprocess left `.images.npy.*.npy` temp files for good."""
        out = tmp_path / "stacks"
        killed = (
            "import os, sys\n"
            "import toolkit.image.stacks as s\n"
            "calls = []\n"
            "real = s.quantise\n"
            "def dying(image):\n"
            "    calls.append(1)\n"
            "    if len(calls) == 50:\n"
            "        os._exit(9)  # as under kill -9: no cleanup\n"
            "    return real(image)\n"
            "s.quantise = dying\n"
            "from toolkit.image.preprocess import preprocess\n"
            f"preprocess(sys.argv[1], sys.argv[2], sessions={[MAP, LIVE]!r}, progress=False)\n"
        )
        proc = subprocess.run([sys.executable, "-c", killed, str(world), str(out)], check=False)
        assert proc.returncode == 9
        assert list((out / MAP).glob(".images.npy.*"))  # what the kill left
        with pytest.raises(DatasetError, match="incomplete preprocess output"):
            open_stacks(out)
        result = run(world, out)
        assert [p for p in out.rglob(".*") if p.name != ".lock"] == []
        for name in (MAP, LIVE):
            scans = len(list((world / name / "velodyne_sync").iterdir()))
            assert len(result.stacks[name]) == len(open_stacks(out).stacks[name]) == scans  # type: ignore[attr-defined]

    def test_outputs_follow_the_umask(self, world: Path, tmp_path: Path) -> None:
        """Regression: every file preprocess wrote was mode 0600 under umask 022."""
        old = os.umask(0o022)
        try:
            run(world, tmp_path / "stacks")
        finally:
            os.umask(old)
        modes = {stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "stacks").rglob("*")
                 if p.is_file()}  # fmt: skip
        assert modes == {0o644}


def test_two_spawned_workers_write_the_same_stacks(world: Path, tmp_path: Path) -> None:
    one = preprocess(world, tmp_path / "one", sessions=[MAP, LIVE], progress=False, workers=1)
    two = preprocess(world, tmp_path / "two", sessions=[MAP, LIVE], progress=False, workers=2)
    for name in (MAP, LIVE):
        np.testing.assert_array_equal(one.stacks[name].images, two.stacks[name].images)
        np.testing.assert_array_equal(one.stacks[name].places, two.stacks[name].places)
    assert open_stacks(tmp_path / "two").map_session == MAP
