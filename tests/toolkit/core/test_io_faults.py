"""Files on disk (issue 15): a full disk and a truncated file are named as such, in one line,
with nothing half-written left behind. A full disk is simulated by making the writer fail
the way each library does (no test mounts a small file system)."""

from __future__ import annotations

import errno
import json
import pathlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors import SafetensorError
from safetensors.torch import save_file

from toolkit.core.errors import DatasetError, MapdiagError
from toolkit.core.io import atomic_path, is_temp, write_json, write_npy, write_text
from toolkit.learn.checkpoint import load_weights_file, save_checkpoint

ROOT = Path(__file__).resolve().parents[3]
ENOSPC = OSError(errno.ENOSPC, "No space left on device")


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if is_temp(p))


def full_text(self: pathlib.Path, data: str, *args: Any, **kwargs: Any) -> int:
    with self.open("w") as f:
        f.write(data[: len(data) // 2])
    raise ENOSPC


def full_npy(path: Any, array: Any, **kwargs: Any) -> None:
    Path(path).write_bytes(b"\x93NUMPY" + b"\0" * 100)
    raise OSError("409600 requested and 99296 written")  # numpy's short write: no errno


def full_safetensors(tensors: Any, path: str, metadata: Any = None) -> None:
    Path(path).write_bytes(b"\0" * 64)
    raise SafetensorError(
        'Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "No '
        'space left on device" })'
    )


def full_faiss(index: Any, path: str) -> None:
    Path(path).write_bytes(b"IxF2")
    raise RuntimeError(
        "Error in faiss::FileIOWriter::operator() at faiss/impl/io.cpp:113: Error: 'ret == nitems'"
        f" failed: write error in {path}: 12 != 400 (No space left on device)"
    )


def small_index() -> Any:
    from retrieval.index import build_index

    rng = np.random.default_rng(0)
    vectors = rng.random((20, 8)).astype(np.float32)
    return build_index(vectors, np.tile(np.eye(4), (20, 1, 1)), np.zeros(20, dtype=np.int64))


class TestDiskFull:
    @pytest.mark.parametrize(
        ("name", "patch", "write"),
        [
            ("out.json", ("pathlib.Path.write_text", full_text), lambda p: write_json(p, {"a": 1})),
            ("out.txt", ("pathlib.Path.write_text", full_text), lambda p: write_text(p, "x" * 99)),
            ("out.npy", ("numpy.save", full_npy), lambda p: write_npy(p, np.zeros(10))),
            (
                "w.safetensors",
                ("toolkit.learn.checkpoint.save_file", full_safetensors),
                lambda p: save_checkpoint(p, {"model": {"w": torch.zeros(3)}}, {"kind": "toy"}),
            ),
            ("index/index.faiss", ("faiss.write_index", full_faiss), lambda p: small_index().write(p.parent)),
        ],
    )  # fmt: skip
    def test_every_writer_names_a_full_disk(
        self,
        tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch,
        name: str,
        patch: tuple[str, Callable[..., Any]],
        write: Callable[[Path], Any],
    ) -> None:
        """Regression: a full disk read "409600 requested and 99296 written", an internal
        SafetensorError or a bare "[Errno 28]" naming no file."""
        import faiss  # noqa: F401 (imported before it is patched)

        dest = tmp_path / name
        dest.parent.mkdir(exist_ok=True)
        monkeypatch.setattr(*patch)
        with pytest.raises(MapdiagError) as err:
            write(dest)
        assert isinstance(err.value, OSError)  # still an OSError for code that catches those
        assert str(err.value) == f"{dest}: no space left on device"
        assert not dest.exists() and leftovers(dest.parent) == []

    def test_a_full_disk_keeps_the_previous_file(
        self, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        dest = write_json(tmp_path / "config.json", {"old": True})
        monkeypatch.setattr("pathlib.Path.write_text", full_text)
        with pytest.raises(MapdiagError, match="config.json: no space left on device"):
            write_json(dest, {"new": True})
        monkeypatch.undo()
        assert json.loads(dest.read_text()) == {"old": True}
        assert leftovers(tmp_path) == []

    def test_a_quota_is_named_and_other_write_errors_pass_unchanged(
        self, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        def over_quota(self: pathlib.Path, data: str, *args: Any, **kwargs: Any) -> int:
            raise OSError(errno.EDQUOT, "Disk quota exceeded")

        def denied(self: pathlib.Path, data: str, *args: Any, **kwargs: Any) -> int:
            raise PermissionError(errno.EACCES, "Permission denied")

        monkeypatch.setattr("pathlib.Path.write_text", over_quota)
        with pytest.raises(MapdiagError, match=r"a\.txt: disk quota exceeded$"):
            write_text(tmp_path / "a.txt", "x")
        monkeypatch.setattr("pathlib.Path.write_text", denied)
        with pytest.raises(PermissionError) as err:
            write_text(tmp_path / "a.txt", "x")
        assert not isinstance(err.value, MapdiagError)
        assert leftovers(tmp_path) == []

    def test_memory_mapped_writers_allocate_their_blocks_first(
        self, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        """Regression: preprocess on a full disk died of "Bus error" (a store into a sparse
        memory-mapped .npy); the blocks are now allocated up front, so a full disk is an
        error before any image is written."""
        from toolkit.core.io import open_npy_memmap

        with atomic_path(tmp_path / "images.npy", suffix=".npy") as tmp:
            images = open_npy_memmap(tmp, np.uint8, (4, 1, 64, 64))
            assert tmp.stat().st_blocks * 512 >= tmp.stat().st_size  # no hole left
            images[:] = 7
            images.flush()
            del images
        assert int(np.load(tmp_path / "images.npy").sum()) == 7 * 4 * 64 * 64

        def no_room(fd: int, offset: int, length: int) -> None:
            raise ENOSPC

        monkeypatch.setattr("os.posix_fallocate", no_room)
        with pytest.raises(MapdiagError, match=r"big\.npy: no space left on device$"):
            with atomic_path(tmp_path / "big.npy", suffix=".npy") as tmp:
                open_npy_memmap(tmp, np.uint8, (4, 1, 64, 64))
        assert leftovers(tmp_path) == []

    def test_image_stacks_are_written_through_allocated_memmaps(
        self, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        from tests.fixtures.camera import quat_csv, write_images
        from toolkit.image.camera import read_image_folder

        write_images(tmp_path / "img", 3)
        csv = quat_csv(tmp_path / "poses.csv", [f"img{i}.png" for i in range(3)])

        def no_room(fd: int, offset: int, length: int) -> None:
            raise ENOSPC

        monkeypatch.setattr("os.posix_fallocate", no_room)
        with pytest.raises(MapdiagError, match="images.npy: no space left on device"):
            read_image_folder(tmp_path / "img", csv, tmp_path / "stack", progress=False)
        assert leftovers(tmp_path / "stack") == []

    def test_no_module_writes_through_a_bare_memmap(self) -> None:
        """Every writable memory map goes through toolkit.core.io.open_npy_memmap (stacks, images)."""
        found = []
        for path in sorted((ROOT / p) for p in ("toolkit", "diagnosis", "retrieval")):
            for source in path.rglob("*.py"):
                if source.name == "io.py" and source.parent.name == "core":
                    continue
                text = source.read_text()
                if "open_memmap(" in text or 'mode="w+"' in text or "mode='w+'" in text:
                    found.append(str(source.relative_to(ROOT)))
        assert found == []

    def test_the_cli_says_it_in_one_line(
        self,
        stacks: Path,
        tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str],
    ) -> None:
        from diagnosis.cli import main

        monkeypatch.setattr("toolkit.learn.checkpoint.save_file", full_safetensors)
        out = tmp_path / "run"
        assert main(["-q", "train-classifier", str(stacks), "--out", str(out), *TRAIN]) == 2
        err = capsys.readouterr().err.strip()
        assert (
            err
            == f"mapdiag train-classifier: error: {out / 'best.safetensors'}: no space left on device"
        )
        assert leftovers(out) == []


TRAIN = ["--train-epochs", "1", "--width", "8", "--train-device", "cpu", "--no-progress"]


@pytest.fixture(scope="module")
def stacks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.synthetic import synthetic_stacks

    return synthetic_stacks(tmp_path_factory.mktemp("stacks"), per_place=10)


def truncate(path: Path, keep: int | float) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(keep if isinstance(keep, int) else len(data) * keep)])
    return path


class TestTruncatedFiles:
    @pytest.mark.parametrize("keep", [0, 5, 12, 0.02, 0.5, -1])
    @pytest.mark.parametrize("kind", ["state dict", "mapdiag checkpoint"])
    def test_a_truncated_safetensors_weights_file_is_named(
        self, tmp_path: Path, keep: int | float, kind: str
    ) -> None:
        """Regression: a truncated `.safetensors` given to `--weights` was an internal
        SafetensorError ("incomplete metadata, file not fully covered")."""
        path = tmp_path / "w.safetensors"
        tensors = {"conv.weight": torch.ones(64, 64), "conv.bias": torch.ones(64)}
        if kind == "state dict":
            save_file(tensors, str(path))
        else:
            save_checkpoint(path, {"model": tensors}, {"kind": "classifier"})
        size = path.stat().st_size
        truncate(path, size - 1 if keep == -1 else keep)
        with pytest.raises(DatasetError) as err:
            load_weights_file(path)
        message = str(err.value)
        assert message.startswith(f"{path}: "), message
        assert "truncated" in message and "\n" not in message

    def test_a_corrupt_header_is_named(self, tmp_path: Path) -> None:
        path = tmp_path / "w.safetensors"
        save_file({"w": torch.ones(8)}, str(path))
        data = bytearray(path.read_bytes())
        data[9:14] = b"#####"
        path.write_bytes(bytes(data))
        with pytest.raises(DatasetError, match=r"w\.safetensors: corrupt safetensors file"):
            load_weights_file(path)

    def test_a_truncated_torch_file_is_named(self, tmp_path: Path) -> None:
        path = tmp_path / "w.pt"
        torch.save({"w": torch.ones(256)}, path)
        truncate(path, 0.5)
        with pytest.raises(DatasetError, match=r"w\.pt: truncated or corrupt torch\.save file"):
            load_weights_file(path)

    def test_the_classifier_names_its_truncated_weights(self, tmp_path: Path) -> None:
        from diagnosis.localizer.classifier import ClassifierConfig, build_model

        path = tmp_path / "w.safetensors"
        save_file({"w": torch.ones(64)}, str(path))
        truncate(path, 0.5)
        with pytest.raises(DatasetError, match="truncated safetensors file"):
            build_model(ClassifierConfig(width=8, weights=str(path)), 1, 4)

    def test_a_truncated_checkpoint_in_a_run_folder_is_named(self, tmp_path: Path) -> None:
        """Both when it is used (named before the folder is called mixed) and on --resume."""
        from tests.fixtures.training import Toy, run
        from toolkit.learn.training import check_trained

        folder = tmp_path / "run"
        run(Toy(3), folder, 3)
        best = truncate(folder / "best.safetensors", 0.5)
        with pytest.raises(DatasetError, match=rf"^{best}: truncated safetensors file \("):
            check_trained(best)
        last = truncate(folder / "last.safetensors", 0.5)
        with pytest.raises(DatasetError, match=rf"^{last}: truncated safetensors file \("):
            run(None, folder, 3, resume=True)

    def test_a_truncated_faiss_index_is_named(self, tmp_path: Path) -> None:
        """Regression: a truncated `index.faiss` was an internal RuntimeError quoting faiss'
        C++ source. (Here its manifest record is made to agree, as for a large index whose
        content the manifest checks by size only.)"""
        from retrieval.index import DescriptorIndex

        folder = small_index().save(tmp_path / "index")
        path = truncate(folder / "index.faiss", 0.5)
        manifest = json.loads((folder / "manifest.json").read_text())
        manifest["files"]["index.faiss"] = {"size": path.stat().st_size}
        (folder / "manifest.json").write_text(json.dumps(manifest))
        with pytest.raises(DatasetError) as err:
            DescriptorIndex.load(folder)
        message = str(err.value)
        assert message.startswith(f"{path}: truncated faiss index (")
        assert "`mapdiag index`" in message and "\n" not in message
