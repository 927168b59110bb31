"""Descriptor extraction: batched, chunked, without gradients, on any device; and loading a
trained descriptor from its checkpoint alone (tensors from safetensors, architecture from the
JSON header: nothing is unpickled)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from retrieval.descriptor import Descriptor, DescriptorConfig, build_descriptor
from toolkit.core.config import from_dict
from toolkit.core.errors import ConfigError
from toolkit.image.stacks import ImageStack
from toolkit.learn.checkpoint import CheckpointError, load_checkpoint
from toolkit.learn.training import check_trained, resolve_device

DESCRIPTOR_KIND = "descriptor"


def as_device(device: str | torch.device) -> torch.device:
    """``auto``/``cpu``/``cuda`` names or a device."""
    return device if isinstance(device, torch.device) else resolve_device(device)


@torch.no_grad()
def embed_images(
    model: Descriptor,
    images: torch.Tensor | np.ndarray,
    *,
    batch_size: int = 64,
    device: str | torch.device = "cpu",
) -> np.ndarray:
    """``Z`` float32 ``[N x dim]`` of images ``[N x C x H x W]`` (float in ``[0, 1]`` or uint8)."""
    if batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    device = as_device(device)
    x = torch.as_tensor(images)
    was_training = model.training
    model.eval().to(device)
    out = [
        model.embed(_to_float(x[s : s + batch_size], device)).float().cpu()
        for s in range(0, len(x), batch_size)
    ]
    model.train(was_training)
    dim = model.config.dim
    return torch.cat(out).numpy() if out else np.zeros((0, dim), dtype=np.float32)


def _to_float(x: torch.Tensor, device: torch.device) -> torch.Tensor:
    x = x.to(device)
    return x.float() / 255.0 if x.dtype == torch.uint8 else x.float()


@torch.no_grad()
def embed_stack(
    model: Descriptor,
    stack: ImageStack,
    indices: Sequence[int] | np.ndarray | None = None,
    *,
    batch_size: int = 64,
    device: str | torch.device = "cpu",
    progress: bool = False,
) -> np.ndarray:
    """``Z`` float32 ``[N x dim]`` of ``stack`` images ``indices`` (default all), in that order.

    Reads the memory-mapped stack one chunk of ``batch_size`` images at a time, so memory stays
    bounded whatever the stack's size.
    """
    from tqdm.auto import tqdm

    if batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    idx = np.arange(len(stack)) if indices is None else np.asarray(indices, dtype=np.int64)
    if len(idx) and (idx.min() < 0 or idx.max() >= len(stack)):
        raise IndexError(f"indices outside the stack {stack.path} of {len(stack)} images")
    device = as_device(device)
    chunks = range(0, len(idx), batch_size)
    out = [
        embed_images(model, stack.images[np.sort(chunk)], batch_size=batch_size, device=device)[
            np.argsort(np.argsort(chunk))
        ]
        for chunk in (
            idx[s : s + batch_size]
            for s in tqdm(chunks, desc="embed", disable=not progress, leave=False)
        )
    ]
    return np.concatenate(out) if out else np.zeros((0, model.config.dim), dtype=np.float32)


def load_descriptor(path: str | Path, device: str | torch.device = "cpu") -> Descriptor:
    """Rebuild ``G`` from a training checkpoint (``best.safetensors`` / ``last.safetensors``).

    The returned model is in eval mode on ``device``, with ``input_shape`` ``(C, H, W)`` set.
    A checkpoint of an unfinished or mixed run folder is refused.
    """
    check_trained(path)
    states, header = load_checkpoint(path)
    if header.get("kind") != DESCRIPTOR_KIND:
        raise CheckpointError(f"{path}: not a descriptor checkpoint ({header.get('kind')!r})")
    arch = from_dict(DescriptorConfig, {**header["architecture"], "weights": ""})
    shape = tuple(int(s) for s in header["input_shape"])
    model = build_descriptor(arch, shape[0])
    model.load_state_dict(states["model"])
    model.input_shape = (shape[0], shape[1], shape[2])
    return model.eval().to(as_device(device))
