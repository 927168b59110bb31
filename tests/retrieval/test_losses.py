"""ConLocGAN losses (seed 002, eqs. (4)-(9)): known values, invariants, error paths."""

from __future__ import annotations

import math

import pytest
import torch

from retrieval.losses import (
    LossConfig,
    contrastive_loss,
    descriptor_loss,
    discriminator_loss,
    generator_adversarial_loss,
    total_generator_loss,
)


def pair_setup(z_orig: torch.Tensor, z_cand: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Anchors = originals; keys = originals then candidates (as the trainer lays them out)."""
    b = len(z_orig)
    rows = torch.arange(b)
    return z_orig, torch.cat([z_orig, z_cand]), rows + b, rows


def test_infonce_known_value() -> None:
    # Orthogonal e1, e2, each its own candidate. Anchor e1: positive cos 1, negatives
    # (e2 original, e2 candidate) cos 0, own key left out:
    # L = -log(e^(1/T) / (e^(1/T) + 2)) = log(1 + 2 e^(-1/T)); same for e2.
    e = torch.eye(2, dtype=torch.float64)  # float64: at 1/T = 10 float32 rounding shows
    anchors, keys, pos, own = pair_setup(e, e)
    for t in (0.1, 0.5):
        got = contrastive_loss(anchors, keys, pos, own, temperature=t)
        assert float(got) == pytest.approx(math.log(1 + 2 * math.exp(-1 / t)), rel=1e-5)


def test_paper_form_known_value() -> None:
    # cos(a, b) = 0.6. Anchor a: positive cos 1, negatives b, b (cos 0.6):
    # eq. (5) L = -log(1 / (0.6 + 0.6)) = log 1.2; same for b.
    a = torch.tensor([1.0, 0.0])
    b = torch.tensor([0.6, 0.8])
    z = torch.stack([a, b])
    anchors, keys, pos, own = pair_setup(z, z)
    got = contrastive_loss(anchors, keys, pos, own, form="paper")
    assert float(got) == pytest.approx(math.log(1.2), rel=1e-6)


def test_paper_form_clamps_non_positive_cosines() -> None:
    # Negatives at cos -1 are clamped to eps: L = -log(1 / (2 eps)) = log(2 eps), finite.
    z = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])
    anchors, keys, pos, own = pair_setup(z, z)
    got = contrastive_loss(anchors, keys, pos, own, form="paper", eps=1e-3)
    assert float(got) == pytest.approx(math.log(2e-3), rel=1e-6)


def test_excluded_negatives_leave_only_the_positive() -> None:
    # Everything but the positive excluded: InfoNCE = -log 1 = 0; paper form defines 0 too.
    e = torch.eye(2)
    anchors, keys, pos, own = pair_setup(e, e)
    exclude = torch.ones(2, 4, dtype=torch.bool)
    for form in ("infonce", "paper"):
        got = contrastive_loss(anchors, keys, pos, own, exclude, form=form)
        assert float(got) == pytest.approx(0.0, abs=1e-7)


def test_contrastive_invariant_to_pair_order_and_scale() -> None:
    torch.manual_seed(0)
    zo, zc = torch.randn(6, 8), torch.randn(6, 8)
    perm = torch.randperm(6)
    base = contrastive_loss(*pair_setup(zo, zc))
    permuted = contrastive_loss(*pair_setup(zo[perm], zc[perm]))
    scaled = contrastive_loss(*pair_setup(3 * zo, zc))  # cosines ignore the norm
    torch.testing.assert_close(base, permuted)
    torch.testing.assert_close(base, scaled)


def test_contrastive_pulls_the_positive() -> None:
    # The gradient step on the anchor moves it towards its positive.
    torch.manual_seed(1)
    zo = torch.randn(4, 8, requires_grad=True)
    zc = torch.randn(4, 8)
    contrastive_loss(*pair_setup(zo, zc)).backward()
    assert zo.grad is not None
    before = torch.cosine_similarity(zo, zc, dim=1)
    after = torch.cosine_similarity(zo - 0.1 * zo.grad, zc, dim=1)
    assert bool((after > before).all())


def test_contrastive_errors() -> None:
    z = torch.eye(2)
    with pytest.raises(ValueError, match="must share D"):
        contrastive_loss(z, torch.eye(3), torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"positive must be \[A\] = \[2\]"):
        contrastive_loss(z, z, torch.tensor([0]))
    with pytest.raises(ValueError, match="unknown contrastive form 'cos'"):
        contrastive_loss(z, z, torch.tensor([0, 1]), form="cos")


def test_adversarial_known_values() -> None:
    zero = torch.zeros(3)
    # D = 0.5 everywhere: each BCE term is log 2.
    assert float(discriminator_loss(zero, zero)) == pytest.approx(2 * math.log(2))
    assert float(generator_adversarial_loss(zero, zero)) == pytest.approx(2 * math.log(2))
    assert float(generator_adversarial_loss(zero, zero, "saturating")) == pytest.approx(
        -2 * math.log(2)
    )
    with pytest.raises(ValueError, match="unknown adversarial form"):
        generator_adversarial_loss(zero, zero, "wgan")


def test_nonsaturating_keeps_gradient_when_d_is_confident() -> None:
    # D sure of itself (logit +8 on originals, -8 on candidates): the saturating loss's
    # gradient w.r.t. the logits is sigmoid(-8) ~ 3e-4, the non-saturating one's ~ 1.
    grads = {}
    for form in ("saturating", "nonsaturating"):
        lo = torch.full((1,), 8.0, requires_grad=True)
        lc = torch.full((1,), -8.0, requires_grad=True)
        generator_adversarial_loss(lo, lc, form).backward()
        assert lo.grad is not None
        grads[form] = float(lo.grad.abs())
    assert grads["saturating"] == pytest.approx(1 / (1 + math.exp(8)), rel=1e-4)
    assert grads["nonsaturating"] == pytest.approx(1 / (1 + math.exp(-8)), rel=1e-4)


def test_descriptor_loss_known_value() -> None:
    # |e1 - e2|_1 = 2, |e1 - e1|_1 = 0: batch mean 1.
    a = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    b = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    assert float(descriptor_loss(a, b)) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="descriptor shapes differ"):
        descriptor_loss(a, b[:1])


@pytest.mark.parametrize(("losses", "expected"), [("self", 1.0), ("self+desc", 1.2), ("full", 1.5)])
def test_ablations_combine_eq_4(losses: str, expected: float) -> None:
    parts = {"self": torch.tensor(1.0), "desc": torch.tensor(2.0), "adv": torch.tensor(3.0)}
    config = LossConfig(losses=losses, lambda_adv=0.1, lambda_desc=0.1)  # type: ignore[arg-type]
    total = total_generator_loss(parts, config)
    assert float(total) == pytest.approx(expected)  # 1 + 0.1 * 2 (+ 0.1 * 3)


def test_loss_config_validates() -> None:
    with pytest.raises(ValueError, match="LossConfig.temperature must be a number > 0"):
        LossConfig(temperature=0.0)
    with pytest.raises(
        ValueError, match=r"LossConfig.lambda_adv must be a number >= 0 \(got -1.0\)"
    ):
        LossConfig(lambda_adv=-1.0)
