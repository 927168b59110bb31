"""Descriptor training: the GAN step, resume, 1 vs 2 processes, loading, retrieval, the CLI.

Run as a script (``torchrun ... test_train_descriptor.py STACK RUN``) it is the worker of the
two-process test.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))

from retrieval.embed import embed_stack, load_descriptor  # noqa: E402
from retrieval.train import (  # noqa: E402
    DescriptorData,
    DescriptorTrainConfig,
    DescriptorTraining,
    descriptor_config,
    pair_augmentation,
    recall_at_1,
    train_descriptor,
)
from toolkit.core.errors import ConfigError, DatasetError  # noqa: E402
from toolkit.image.stacks import ImageStack  # noqa: E402
from toolkit.learn import augment  # noqa: E402
from toolkit.learn.checkpoint import load_checkpoint, read_header  # noqa: E402
from toolkit.learn.training import Dist, epoch_generator  # noqa: E402


def tiny_config(**overrides: Any) -> DescriptorTrainConfig:
    """A seconds-sized run: 32 px images, 8-channel G, batch 8, one thread."""
    base: dict[str, Any] = {
        "train": {"epochs": 1, "batch_size": 8, "device": "cpu", "threads": 1},
        "model": {"width": 8, "dim": 32, "disc_width": 8},
        "augment": {"mask_sides": [8, 16]},
        "lr": 1e-3,
    }
    for key, value in overrides.items():
        base[key] = {**base[key], **value} if isinstance(value, dict) and key in base else value
    return descriptor_config("default", **base)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> ImageStack:
    from tests.synthetic import place_pattern_stack

    # 4 places x 6 images x 3 traversals; traversal 2 is the test split, 43 images train.
    return place_pattern_stack(
        tmp_path_factory.mktemp("desc") / "map", n_places=4, per_place=6, traversals=3
    )


def weights(path: Path) -> dict[str, dict[str, torch.Tensor]]:
    states, _ = load_checkpoint(path)
    return {"model": states["model"], "discriminator": states["discriminator"]}


def test_data_uses_training_split_only(stack: ImageStack) -> None:
    data = DescriptorData.from_stack(stack, tiny_config())
    train = set(data.splits.train.tolist())
    assert set(data.pairs.anchors.tolist()) <= train
    assert set(data.pairs.candidates.tolist()) <= train
    assert set(data.database.tolist()) == train
    # Traversals 0 and 1 sit 0.5 m apart on the same x grid: every training image has one.
    assert data.pairs.summary()["with_candidates"] == len(train) == 43


def test_too_few_pairs_is_a_clear_error(stack: ImageStack) -> None:
    with pytest.raises(DatasetError, match="candidate match within 0.1 m"):
        DescriptorData.from_stack(stack, tiny_config(pairs={"d_lambda_m": 0.1}))


def test_one_gan_step_changes_g_and_d(stack: ImageStack) -> None:
    config = tiny_config()
    task = DescriptorTraining(config, DescriptorData.from_stack(stack, config), Dist())
    g0 = {k: v.clone() for k, v in task.g.state_dict().items()}
    d0 = {k: v.clone() for k, v in task.d.state_dict().items()}
    gen = epoch_generator(0, 0, 2)
    aug = (
        augment.draw(config.augment, 8, 32, 32, gen),
        augment.draw(config.augment, 8, 32, 32, gen),
    )
    pairs = task.data.pairs
    logs = task.step(pairs.anchors[:8], pairs.draw(gen)[:8], aug)
    assert set(logs) == {"d", "self", "desc", "adv", "total"}
    assert all(np.isfinite(v) for v in logs.values())
    # eq. (4): total = L_self + lambda_desc L_desc + lambda_adv L_adv
    lam_desc, lam_adv = config.loss.lambda_desc, config.loss.lambda_adv
    assert logs["total"] == pytest.approx(
        logs["self"] + lam_desc * logs["desc"] + lam_adv * logs["adv"]
    )
    assert any(not torch.equal(g0[k], v) for k, v in task.g.state_dict().items())
    assert any(not torch.equal(d0[k], v) for k, v in task.d.state_dict().items())


def test_self_ablation_never_trains_d(stack: ImageStack) -> None:
    config = tiny_config(loss={"losses": "self"})
    task = DescriptorTraining(config, DescriptorData.from_stack(stack, config), Dist())
    d0 = {k: v.clone() for k, v in task.d.state_dict().items()}
    logs = task.train_epoch(0, progress=False)
    assert "d" not in logs and "adv" not in logs
    assert logs["total"] == pytest.approx(logs["self"])
    assert all(torch.equal(d0[k], v) for k, v in task.d.state_dict().items())


def test_resume_reproduces_an_uninterrupted_run(stack: ImageStack, tmp_path: Path) -> None:
    full = train_descriptor(
        stack, tmp_path / "full", tiny_config(train={"epochs": 2}), progress=False
    )
    train_descriptor(stack, tmp_path / "cut", tiny_config(train={"epochs": 1}), progress=False)
    resumed = train_descriptor(
        stack, tmp_path / "cut", tiny_config(train={"epochs": 2}), resume=True, progress=False
    )
    assert [r["epoch"] for r in resumed.history] == [0.0, 1.0]
    a, b = weights(full.last_path), weights(resumed.last_path)
    for part in a:
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), f"{part}.{key}"
    assert read_header(resumed.last_path)["epoch"] == 1


def test_resume_with_another_config_is_refused(stack: ImageStack, tmp_path: Path) -> None:
    train_descriptor(stack, tmp_path, tiny_config(), progress=False)
    with pytest.raises(ConfigError, match="different configuration"):
        train_descriptor(stack, tmp_path, tiny_config(lr=5e-4), resume=True, progress=False)


def test_checkpoint_rebuilds_the_descriptor(stack: ImageStack, tmp_path: Path) -> None:
    result = train_descriptor(stack, tmp_path, tiny_config(), progress=False)
    assert result.pairs["with_candidates"] == 43
    assert (tmp_path / "config.json").exists() and (tmp_path / "metrics.csv").exists()
    model = load_descriptor(result.best_path)
    assert model.input_shape == (1, 32, 32) and not model.training
    db = np.arange(len(stack))
    z = embed_stack(model, stack, db, batch_size=16)
    assert z.shape == (len(stack), 32) and z.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(z, axis=1), 1.0, atol=1e-5)
    # Embedding order follows the indices asked for, whatever the chunking.
    rev = embed_stack(model, stack, db[::-1].copy(), batch_size=7)
    np.testing.assert_allclose(rev, z[::-1], atol=1e-6)
    # Every database image retrieves itself first (L1 distance 0, all images distinct).
    nearest = torch.cdist(torch.from_numpy(z), torch.from_numpy(z), p=1).argmin(1).numpy()
    np.testing.assert_array_equal(nearest, db)


def test_load_refuses_other_checkpoints(tmp_path: Path) -> None:
    from toolkit.learn.checkpoint import CheckpointError, save_checkpoint

    path = save_checkpoint(tmp_path / "c.safetensors", {"model": {}}, {"kind": "classifier"})
    with pytest.raises(CheckpointError, match="not a descriptor checkpoint"):
        load_descriptor(path)


def test_recall_at_1_known_values() -> None:
    # Queries at x = 0, 10, 100; database at x = 1 and 12. Query 0's nearest descriptor (L1)
    # is db 0, 1 m away: right. Query 1's is db 0 too (L1 0.1 vs 1.8), 9 m away: wrong,
    # though db 1 lies 2 m away. Query 2 has no database image within 5 m: left out.
    # Recall = 1 / 2 over 2 counted queries.
    qz = np.array([[0.0, 0.0], [0.0, 0.2], [1.0, 1.0]], dtype=np.float32)
    dz = np.array([[0.0, 0.1], [1.0, 1.0]], dtype=np.float32)
    qxy = np.array([[0.0, 0.0], [10.0, 0.0], [100.0, 0.0]])
    dxy = np.array([[1.0, 0.0], [12.0, 0.0]])
    assert recall_at_1(qz, qxy, dz, dxy, 5.0) == (0.5, 2)
    with pytest.raises(DatasetError, match="database is empty"):
        recall_at_1(qz, qxy, dz[:0], dxy[:0], 5.0)


def test_recall_at_1_leaves_out_the_query_traversal() -> None:
    # Query (traversal 0) at x = 0. Database: its own traversal's image at x = 1 (descriptor
    # identical: nearest) and traversal 1's images at x = 2 and 50. Without groups the
    # nearest (x = 1) is right. With groups x = 1 is out; the nearest left is x = 50 (L1 0.5
    # vs 0.9): wrong, though x = 2 is a positive. A traversal-1 query at x = 50 has only its
    # own traversal near it and is not counted.
    qz = np.array([[0.0], [5.0]], dtype=np.float32)
    dz = np.array([[0.0], [0.9], [0.5]], dtype=np.float32)
    qxy = np.array([[0.0, 0.0], [50.0, 0.0]])
    dxy = np.array([[1.0, 0.0], [2.0, 0.0], [50.0, 0.0]])
    assert recall_at_1(qz[:1], qxy[:1], dz, dxy, 5.0) == (1.0, 1)
    q_groups, db_groups = np.array([0, 1]), np.array([0, 1, 1])
    assert recall_at_1(qz, qxy, dz, dxy, 5.0, q_groups, db_groups) == (0.0, 1)
    with pytest.raises(ValueError, match="both query_groups and db_groups"):
        recall_at_1(qz, qxy, dz, dxy, 5.0, q_groups)


@pytest.mark.parametrize("mode", ["one", "both"])
def test_pair_masks(mode: str) -> None:
    config = tiny_config(pair_masks=mode, augment={"mask_probability": 0.6})
    orig, cand = pair_augmentation(config, 400, 32, 32, torch.Generator().manual_seed(0))
    both = int((orig.masked & cand.masked).sum())
    # one: never both. both: independent draws, 0.6^2 of 400 = 144 expected.
    assert both == 0 if mode == "one" else 100 < both < 190
    assert bool(orig.masked.any()) and bool(cand.masked.any())
    assert not torch.equal(orig.shift, cand.shift)  # each member keeps its own shift


def test_presets() -> None:
    assert descriptor_config("self").loss.losses == "self"
    paper = descriptor_config("paper", train={"epochs": 3})
    assert paper.model.backbone == "vgg16" and paper.loss.contrastive == "paper"
    assert paper.train.epochs == 3 and paper.lr == 2e-5
    with pytest.raises(ConfigError, match="unknown descriptor preset"):
        descriptor_config("fast")
    with pytest.raises(ConfigError, match="unknown option"):
        descriptor_config(loss={"lambda": 1.0})


@pytest.mark.slow
def test_two_processes_match_one(stack: ImageStack, tmp_path: Path) -> None:
    """2 gloo processes (global batch 16 = 2 x 8, 2 steps) reach the single-process weights.

    Plain SGD: its update is linear in the gradient, so equal weights mean equal gradients,
    including the InfoNCE gradient through the gathered negatives (Adam would hide a scale).
    """
    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists():
        pytest.skip(f"{torchrun} not found")
    one = train_descriptor(stack, tmp_path / "one", worker_config(), progress=False)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    cmd = [str(torchrun), "--standalone", "--nproc_per_node", "2", __file__]
    cmd += [str(stack.path), str(tmp_path / "two")]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    a, b = weights(one.last_path), weights(tmp_path / "two" / "last.safetensors")
    for part in a:
        for key in a[part]:
            torch.testing.assert_close(a[part][key], b[part][key], atol=1e-5, rtol=0)
    assert read_header(tmp_path / "two" / "last.safetensors")["runtime"]["world_size"] == 2


def worker_config() -> DescriptorTrainConfig:
    # Global batch 16 over the 43 training pairs: 2 steps.
    return tiny_config(optimizer="sgd", lr=0.05, train={"batch_size": 16})


def test_cli_trains_and_reports(stack: ImageStack, tmp_path: Path, capsys: Any) -> None:
    from diagnosis.cli import main
    from tests.synthetic import preprocess_folder, write_stack
    from toolkit.image.bev import BEVConfig
    from toolkit.image.places import PlaceConfig, PlaceTable

    # A `mapdiag preprocess`-shaped folder around a copy of the synthetic stack.
    out = tmp_path / "stacks"
    copy = write_stack(
        out / "map", np.asarray(stack.images), stack.poses, stack.traversals, stack.places,
        "map", BEVConfig(size=32),
    )  # fmt: skip
    preprocess_folder(
        out, {"map": copy}, PlaceTable.build(stack.xy, PlaceConfig(min_images=1)), "map"
    )
    flags = ["--train-epochs", "1", "--train-batch-size", "8", "--device", "cpu"]
    flags += ["--model-width", "8", "--model-dim", "16", "--model-disc-width", "8"]
    flags += ["--augment-mask-sides", "8", "16", "--loss-losses", "self+desc", "--no-progress"]
    rc = main(["train-descriptor", str(out), "--out", str(tmp_path / "run"), *flags])
    shown = capsys.readouterr().out
    assert rc == 0
    assert "pairs: 43 of 43 training images" in shown
    assert "best val recall@1 (5 m)" in shown and "best.safetensors" in shown
    header = read_header(tmp_path / "run" / "best.safetensors")
    assert header["config"]["loss"]["losses"] == "self+desc"
    assert header["architecture"]["dim"] == 16


def test_cli_user_error_is_one_line(tmp_path: Path, capsys: Any) -> None:
    from diagnosis.cli import main

    rc = main(["train-descriptor", str(tmp_path / "none"), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.count("\n") == 0 and "none: does not exist" in err
    (tmp_path / "empty").mkdir()
    rc = main(["train-descriptor", str(tmp_path / "empty"), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.count("\n") == 0 and "no preprocessed stacks here" in err


if __name__ == "__main__":
    # Worker of test_two_processes_match_one, launched by torchrun.
    train_descriptor(ImageStack(sys.argv[1]), sys.argv[2], worker_config(), progress=False)
