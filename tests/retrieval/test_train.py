"""Descriptor training: the GAN step, resume, 1 vs 2 processes, loading, the CLI.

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
    train_descriptor,
)
from tests.fixtures.descriptor import tiny_config  # noqa: E402
from toolkit.core.errors import ConfigError  # noqa: E402
from toolkit.image.stacks import ImageStack  # noqa: E402
from toolkit.learn import augment  # noqa: E402
from toolkit.learn.checkpoint import load_checkpoint, read_header  # noqa: E402
from toolkit.learn.training import Dist, epoch_generator  # noqa: E402


def weights(path: Path) -> dict[str, dict[str, torch.Tensor]]:
    states, _ = load_checkpoint(path)
    return {"model": states["model"], "discriminator": states["discriminator"]}


def test_the_split_out_names_still_import_from_train() -> None:
    import retrieval.train as train
    from retrieval import train_config, training_data, validation

    assert train.descriptor_config is train_config.descriptor_config
    assert train.PRESETS is train_config.PRESETS
    assert train.DescriptorData is training_data.DescriptorData
    assert train.pair_augmentation is training_data.pair_augmentation
    assert train.recall_at_1 is validation.recall_at_1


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


def test_mined_batches_hold_each_anchor_beside_its_hardest_negatives(stack: ImageStack) -> None:
    from retrieval.mining import hardest_negatives

    config = tiny_config(mining={"hard_negatives": 3, "negative_radius_m": 7.0})
    task = DescriptorTraining(config, DescriptorData.from_stack(stack, config), Dist())
    batches = task.mined_batches(torch.Generator().manual_seed(0))
    anchors = task.data.pairs.anchors
    assert all(len(b) == 8 for b in batches) and len(batches) == len(anchors) // 8
    flat = np.concatenate(batches)
    assert len(set(flat.tolist())) == len(flat)  # no anchor twice in an epoch
    z = embed_stack(task.g, stack, anchors)
    hard = hardest_negatives(z, task.xy[anchors], 3, 7.0)
    first = batches[0]
    assert first[1:4].tolist() == hard[first[0]].tolist()  # the cache of the current G
    assert (np.linalg.norm(task.xy[anchors[first[1:4]]] - task.xy[anchors[first[0]]], axis=1)
            > 7.0).all()  # fmt: skip
