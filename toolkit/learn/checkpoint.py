"""Checkpoints that never unpickle: tensors in safetensors, everything else as JSON.

One ``.safetensors`` file holds the tensors and, in its metadata, a JSON header (config,
versions, epoch, metrics, the non-tensor parts of optimizer states). A copy of the header is
written beside it as ``.json`` for humans. Writes are atomic, so a checkpoint on disk is always
complete: an interrupted run resumes from the last one.

What a reader refuses, by name, in one line: a truncated or corrupt file
(:class:`CorruptFileError`, a :class:`~toolkit.core.errors.DatasetError`: "truncated safetensors
file (N of the M bytes its header promises)"), tensors that are not finite (a diverged run's),
and -- :func:`check_trained` -- a checkpoint inside a training run folder whose run is not
finished (interrupted or still running) or is mixed. A checkpoint file outside any run folder
is taken as it is: copying a checkpoint out of its run folder is how one uses an unfinished
run's weights on purpose.
"""

from __future__ import annotations

import json
import pickle
import platform
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from toolkit import __version__
from toolkit.core.errors import DatasetError, MapdiagError
from toolkit.core.io import atomic_path, read_json, write_json

HEADER_KEY = "mapdiag_header"
#: The run-folder kind of training runs (:mod:`toolkit.learn.training` writes them).
TRAINING_KIND = "training run"
#: How torch.save files begin (a zip archive).
_ZIP_MAGIC = b"PK\x03\x04"


class CheckpointError(MapdiagError):
    """A checkpoint file is missing, not a mapdiag checkpoint, or does not fit the model."""


class CorruptFileError(CheckpointError, DatasetError):
    """A weights or checkpoint file is truncated or corrupt (an interrupted copy, a full disk)."""


def versions() -> dict[str, str]:
    return {
        "mapdiag": __version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def flatten_state(prefix: str, state: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """Move every tensor of a nested state (dicts/lists) into ``tensors``; return the rest.

    Tensors are replaced by ``{"__tensor__": key}`` so :func:`unflatten_state` can put them back.
    """
    if isinstance(state, torch.Tensor):
        key = prefix
        tensors[key] = state.detach().cpu().contiguous()
        return {"__tensor__": key}
    if isinstance(state, dict):
        return {
            "__dict__": [[k, flatten_state(f"{prefix}.{k}", v, tensors)] for k, v in state.items()]
        }
    if isinstance(state, (list, tuple)):
        return [flatten_state(f"{prefix}.{i}", v, tensors) for i, v in enumerate(state)]
    if isinstance(state, (np.floating, np.integer)):
        return state.item()
    return state


def unflatten_state(state: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(state, dict) and "__tensor__" in state:
        return tensors[state["__tensor__"]]
    if isinstance(state, dict) and "__dict__" in state:
        return {k: unflatten_state(v, tensors) for k, v in state["__dict__"]}
    if isinstance(state, list):
        return [unflatten_state(v, tensors) for v in state]
    return state


def save_checkpoint(path: str | Path, states: dict[str, Any], header: dict[str, Any]) -> Path:
    """Write nested ``states`` (module/optimizer/scheduler state dicts) and ``header``."""
    path = Path(path)
    tensors: dict[str, torch.Tensor] = {}
    structure = {name: flatten_state(name, s, tensors) for name, s in states.items()}
    full_header = {**header, "versions": versions(), "structure": structure}
    with atomic_path(path, suffix=".safetensors") as tmp:
        save_file(tensors, str(tmp), metadata={HEADER_KEY: json.dumps(full_header)})
    write_json(
        path.with_suffix(".json"), {k: v for k, v in full_header.items() if k != "structure"}
    )
    return path


def safetensors_damage(path: str | Path) -> str | None:
    """How a file that safetensors refuses is broken -- "truncated safetensors file (N of the M
    bytes its header promises)" or "corrupt safetensors file (...)" -- or None when it does not
    look like a safetensors file at all (8-byte header length, then a JSON object)."""
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        return "empty file (0 bytes): truncated, or never written"
    with path.open("rb") as f:
        head = f.read(9)
        if len(head) < 9:
            return f"truncated safetensors file ({size} bytes, shorter than its header)"
        length = int.from_bytes(head[:8], "little")
        if head[8:9] != b"{":
            return None
        if 8 + length > size:
            return f"truncated safetensors file ({size} bytes; its header alone is {8 + length})"
        f.seek(8)
        raw = f.read(length)
    try:
        table = json.loads(raw)
        ends = [int(v["data_offsets"][1]) for k, v in table.items() if k != "__metadata__"]
    except (ValueError, TypeError, KeyError, IndexError, AttributeError):
        return "corrupt safetensors file (its header is not a valid tensor table)"
    need = 8 + length + max(ends, default=0)
    if size < need:
        return f"truncated safetensors file ({size} of the {need} bytes its header promises)"
    if size > need:
        return f"corrupt safetensors file ({size} bytes, {size - need} more than its header lists)"
    return "corrupt safetensors file"


def _refused(path: Path, exc: Exception) -> CheckpointError:
    """The error for a file safetensors cannot open: truncated/corrupt, or not safetensors."""
    why = safetensors_damage(path)
    if why is not None:
        return CorruptFileError(f"{path}: {why}; copy or write it again, or use another file")
    return CheckpointError(f"{path}: not a safetensors checkpoint ({_first_reason(exc)})")


def read_metadata(path: str | Path) -> dict[str, str]:
    """The string metadata of a safetensors file (:class:`CorruptFileError` when it is
    truncated or corrupt)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except Exception as exc:  # safetensors raises its own error types
        raise _refused(path, exc) from exc


def read_header(path: str | Path) -> dict[str, Any]:
    """The JSON header of a checkpoint, without loading its tensors."""
    path = Path(path)
    meta = read_metadata(path)
    if HEADER_KEY not in meta:
        raise CheckpointError(f"{path}: safetensors file without a mapdiag header")
    try:
        return dict(json.loads(meta[HEADER_KEY]))
    except (ValueError, TypeError) as exc:
        raise CorruptFileError(
            f"{path}: corrupt checkpoint (its mapdiag header is not JSON)"
        ) from exc


def non_finite(tensors: dict[str, torch.Tensor]) -> str | None:
    """The first floating-point tensor holding a NaN or an infinity, by name (None: none)."""
    for key, value in tensors.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            return key
    return None


def _read_tensors(path: Path, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """Every tensor of a safetensors file; refuses a truncated file or non-finite values."""
    tensors: dict[str, torch.Tensor] = {}
    try:
        with safe_open(str(path), framework="pt", device=str(device)) as f:
            for key in f.keys():
                tensors[key] = f.get_tensor(key)
    except Exception as exc:
        raise _refused(path, exc) from exc
    bad = non_finite(tensors)
    if bad is not None:
        raise CheckpointError(
            f"{path}: holds non-finite values ({bad}): the weights of a diverged training; "
            "train again (e.g. with a lower --lr) with --overwrite or into a new --out"
        )
    return tensors


def load_checkpoint(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(states, header)`` from :func:`save_checkpoint` (no pickle involved)."""
    path = Path(path)
    header = read_header(path)
    tensors = _read_tensors(path, device)
    structure = header.pop("structure")
    states = {name: unflatten_state(s, tensors) for name, s in structure.items()}
    return states, header


def check_trained(path: str | Path) -> None:
    """Refuse a checkpoint inside a training run folder whose run is unfinished (interrupted
    or still running) or mixed (the file is not the run's, or the run's files changed).

    Whoever names the file, the answer is the same: results of an unfinished run would pass
    for the run's. A checkpoint with no training-run manifest beside it is taken as it is --
    copy a checkpoint out of its run folder to use an unfinished run's weights on purpose.
    """
    path = Path(path)
    folder = path.parent
    manifest_path = folder / "manifest.json"
    if not manifest_path.is_file():
        return
    header = read_header(path)  # a truncated file is named as such first
    manifest = read_json(manifest_path)
    if not isinstance(manifest, dict) or manifest.get("kind") != TRAINING_KIND:
        return  # a checkpoint kept in some other folder of mapdiag's
    if not manifest.get("complete"):
        at = _progress(folder)
        raise CheckpointError(
            f"{path}: from an unfinished training run ({folder}: interrupted or still "
            f"running{at}); finish it by rerunning its training command with --resume, or "
            "copy the file out of the run folder to use these weights as they are"
        )
    from toolkit.core.runfolder import read_manifest

    try:
        read_manifest(folder, TRAINING_KIND)
    except DatasetError as exc:
        raise CheckpointError(
            f"{exc}; train it again with --overwrite, or use a checkpoint of a finished run"
        ) from exc
    run = header.get("run")
    if run is not None and run != manifest.get("fingerprint"):
        raise CheckpointError(
            f"{path}: not a checkpoint of the run in {folder} (another run's file)"
        )


def _progress(folder: Path) -> str:
    """The progress of a run folder from its last checkpoint: ", N of M epochs done"."""
    try:
        last = read_header(folder / "last.safetensors")
        total = last.get("runtime", {}).get("epochs")
        done = int(last["epoch"]) + 1
    except (MapdiagError, KeyError, TypeError, ValueError):
        return ", no epoch finished"
    return f", {done} of {total} epochs done" if total else f", {done} epochs done"


def _first_reason(exc: BaseException) -> str:
    """The gist of a torch loading error on one line, without its advice or colour codes
    (torch's weights-only refusal spans a dozen lines around one "WeightsUnpickler error")."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    found = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    first = found.group(1) if found else next((ln for ln in text.splitlines() if ln.strip()), "")
    sentence = first.strip().split(". ")[0].rstrip(".")
    return sentence or type(exc).__name__


def load_weights_file(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict from a local weights file: a mapdiag checkpoint (its model), a plain
    ``.safetensors`` state dict, or a ``torch.save`` file read with ``weights_only=True``
    (never unpickles arbitrary objects)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: weights file not found")
    if path.suffix == ".safetensors":
        if HEADER_KEY not in read_metadata(path):  # a plain state dict
            return _read_tensors(path)
        check_trained(path)  # a mapdiag checkpoint: its model's weights, of a finished run
        states, _ = load_checkpoint(path)
        return dict(states["model"])
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of files
            warnings.simplefilter("ignore")  # that it then refuses anyway
            state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{path}: not a safetensors/weights-only file: it holds pickled objects "
            f"({_first_reason(exc)}), and mapdiag never unpickles a file; save the state dict "
            "alone (safetensors.torch.save_file, or torch.save(model.state_dict()))"
        ) from exc
    except Exception as exc:  # torch raises RuntimeError, EOFError, ... for broken files
        with path.open("rb") as f:
            torch_file = f.read(4) == _ZIP_MAGIC
        if torch_file:
            raise CorruptFileError(
                f"{path}: truncated or corrupt torch.save file ({_first_reason(exc)}); copy or "
                "write it again, or use another file"
            ) from exc
        raise CheckpointError(
            f"{path}: not a safetensors/weights-only file ({_first_reason(exc)})"
        ) from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: expected a state dict of tensors")
    bad = non_finite(state)
    if bad is not None:
        raise CheckpointError(f"{path}: holds non-finite values ({bad}); use other weights")
    return state
