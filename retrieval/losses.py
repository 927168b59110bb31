"""ConLocGAN's losses (seed 002, eqs. (4)-(9)):
``L = L_self + lambda_adv L_adv + lambda_desc L_desc``.

* ``L_self`` (eqs. (5)-(7)): contrastive over the batch. For the anchor ``Z_orig[i]`` the
  positive is its candidate ``Z_cand[i]`` and the negatives are the other originals and the
  other candidates. Default form ``infonce``: the cross-entropy of ``exp(cos / temperature)``
  with the positive in the denominator (InfoNCE, van den Oord et al. 2018); the raw cosine of
  eq. (5) has a bounded range and barely separates negatives. ``T = 0.05``: ``L_desc`` is an
  L1 norm, which grows with ``sqrt(dim)``, and at ``T = 0.1`` it outweighed ``L_self`` on the
  tiny world (masked pairs, 256-d): ``L_self`` stayed at ``log(2B - 1)`` while the mean
  cosine between descriptors rose from 0.96 to 0.98 (collapse); at 0.05 it fell to 0.94.
  The paper's literal ratio ``cos_pos / sum cos_neg`` (positive not in the denominator) is
  the form ``paper``; cosines are clamped to ``eps`` there, because the log of a
  non-positive ratio is undefined (a clamped term gives no gradient; ``L_desc`` still pulls
  such a pair together).
* ``L_adv`` (eq. (8)): ``D`` maximises ``log D(F_orig) + log(1 - D(F_cand))``; ``G`` minimises
  the same term. For ``G`` the default is the *non-saturating* form (Goodfellow et al. 2014):
  the labels are swapped, ``-log(1 - D(F_orig)) - log D(F_cand)``, whose gradient stays large
  when ``D`` is confident, where the literal (``saturating``) ``log D(F_orig) + log(1 -
  D(F_cand))`` vanishes; the literal form stays selectable.
* ``L_desc`` (eq. (9)): ``|Z_orig - Z_cand|_1`` per pair, mean over the batch.

* ``lambda_adv = lambda_desc = 0.01``, not the paper's 0.1 (the ``paper`` preset keeps 0.1):
  at 0.1 the L1 term, which grows with ``sqrt(dim)``, still wins over ``L_self`` on the small
  world: validation recall@1 at 5 m fell from epoch 1 to 2 (seed-1 world: 0.74 -> 0.53 full,
  0.75 -> 0.64 ``self+desc``) while ``L_self`` alone rose (0.82 -> 0.96); at 0.01 the full
  loss tracks it (0.82 -> 0.96). Tuned on the map season's validation split of another world
  seed, never on query seasons.

``losses`` names the ablations: ``self`` (``L_self`` only), ``self+desc``, ``full``.
Everything here is a pure function of tensors; gathering over ranks is the trainer's job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F

from toolkit.core.config import check_fields, param

LOSS_SETS: tuple[str, ...] = ("self", "self+desc", "full")


@dataclass(frozen=True)
class LossConfig:
    losses: Literal["self", "self+desc", "full"] = param(
        "full", "loss terms: self (L_self only), self+desc, full (+ adversarial, seed 002 eq. 4)"
    )
    contrastive: Literal["infonce", "paper"] = param(
        "infonce", "L_self form: infonce (exp(cos/T)) or paper (raw cosine ratio, eq. 5)"
    )
    temperature: float = param(0.05, "InfoNCE temperature T (0.1 let L_desc collapse Z)", "> 0")
    symmetric: bool = param(
        True, "also anchor each candidate (its original = positive); the paper anchors originals"
    )
    negative_exclusion_m: float = param(
        5.0,
        "drop negatives within this distance [m] of the anchor (they are true matches for "
        "recall at 5 m); 0 = every other sample is a negative (the paper)",
        ">= 0",
    )
    lambda_adv: float = param(
        0.01, "weight of L_adv (seed 002 IV-C: 0.1; see the module docstring)", ">= 0"
    )
    lambda_desc: float = param(
        0.01, "weight of L_desc (seed 002 IV-C: 0.1; see the module docstring)", ">= 0"
    )
    adv_form: Literal["nonsaturating", "saturating"] = param(
        "nonsaturating", "G's adversarial loss: nonsaturating (swapped labels) or saturating"
    )
    eps: float = param(1e-6, "paper form: lower clamp of the cosines", "> 0")

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.temperature > 0:
            raise ValueError(f"temperature must be positive, got {self.temperature}")
        if self.negative_exclusion_m < 0:
            raise ValueError("negative_exclusion_m must be >= 0")
        if self.lambda_adv < 0 or self.lambda_desc < 0:
            raise ValueError("lambda_adv and lambda_desc must be >= 0")
        if not self.eps > 0:
            raise ValueError("eps must be positive")

    @property
    def adversarial(self) -> bool:
        return self.losses == "full"

    @property
    def descriptor_term(self) -> bool:
        return self.losses in ("self+desc", "full")


def contrastive_loss(
    anchors: torch.Tensor,
    keys: torch.Tensor,
    positive: torch.Tensor,
    own: torch.Tensor | None = None,
    exclude: torch.Tensor | None = None,
    *,
    form: str = "infonce",
    temperature: float = 0.1,
    eps: float = 1e-6,
) -> torch.Tensor:
    """``L_self`` (eqs. (5)-(7)), mean over anchors.

    Args:
        anchors: ``[A x D]`` descriptors (any norm; cosines are taken).
        keys: ``[K x D]`` the positives and negatives (e.g. all originals then all candidates).
        positive: int64 ``[A]`` index into ``keys`` of each anchor's positive.
        own: int64 ``[A]`` index into ``keys`` of the anchor itself (left out), or None.
        exclude: bool ``[A x K]`` keys that are no negatives of an anchor (near it), or None;
            the positive is never excluded.
        form: ``infonce`` (``exp(cos / temperature)``, positive in the denominator) or
            ``paper`` (``-log(cos_pos / sum cos_neg)``, cosines clamped to ``eps``).
    Returns:
        Scalar loss.
    """
    if anchors.ndim != 2 or keys.ndim != 2 or anchors.shape[1] != keys.shape[1]:
        raise ValueError(
            f"anchors [A, D] and keys [K, D] must share D, got {list(anchors.shape)} and "
            f"{list(keys.shape)}"
        )
    if positive.shape != (len(anchors),):
        raise ValueError(f"positive must be [A] = [{len(anchors)}], got {list(positive.shape)}")
    if form not in ("infonce", "paper"):
        raise ValueError(f"unknown contrastive form {form!r}; use infonce or paper")
    cos = F.normalize(anchors, dim=1) @ F.normalize(keys, dim=1).T  # [A, K]
    rows = torch.arange(len(anchors), device=anchors.device)
    drop = torch.zeros_like(cos, dtype=torch.bool)
    if exclude is not None:
        drop |= exclude.to(cos.device)
    if own is not None:
        drop[rows, own] = True
    drop[rows, positive] = False
    if form == "infonce":
        logits = (cos / temperature).masked_fill(drop, -math.inf)
        return F.cross_entropy(logits, positive)
    log_f = cos.clamp(min=eps).log()
    negatives = log_f.masked_fill(drop, -math.inf)
    negatives[rows, positive] = -math.inf
    # An anchor without any negative has an empty sum: its term is defined as 0.
    log_den = torch.logsumexp(negatives, dim=1)
    has_neg = torch.isfinite(log_den)
    terms = torch.where(has_neg, log_den - log_f[rows, positive], torch.zeros_like(log_den))
    return terms.mean()


def discriminator_loss(logit_orig: torch.Tensor, logit_cand: torch.Tensor) -> torch.Tensor:
    """``D``'s side of eq. (8): ``-[log D(F_orig) + log(1 - D(F_cand))]``, mean over ``[B]``."""
    return F.binary_cross_entropy_with_logits(
        logit_orig, torch.ones_like(logit_orig)
    ) + F.binary_cross_entropy_with_logits(logit_cand, torch.zeros_like(logit_cand))


def generator_adversarial_loss(
    logit_orig: torch.Tensor, logit_cand: torch.Tensor, form: str = "nonsaturating"
) -> torch.Tensor:
    """``G``'s side of eq. (8) from ``D``'s logits ``[B]`` (see the module docstring)."""
    if form == "nonsaturating":
        return F.binary_cross_entropy_with_logits(
            logit_orig, torch.zeros_like(logit_orig)
        ) + F.binary_cross_entropy_with_logits(logit_cand, torch.ones_like(logit_cand))
    if form == "saturating":
        return -discriminator_loss(logit_orig, logit_cand)
    raise ValueError(f"unknown adversarial form {form!r}; use nonsaturating or saturating")


def descriptor_loss(z_orig: torch.Tensor, z_cand: torch.Tensor) -> torch.Tensor:
    """``L_desc`` (eq. (9)): L1 distance ``|Z_orig - Z_cand|_1`` ``[B x D] -> []``, batch mean."""
    if z_orig.shape != z_cand.shape:
        raise ValueError(f"descriptor shapes differ: {list(z_orig.shape)} vs {list(z_cand.shape)}")
    return (z_orig - z_cand).abs().sum(dim=1).mean()


def total_generator_loss(parts: dict[str, torch.Tensor], config: LossConfig) -> torch.Tensor:
    """Eq. (4) over the terms ``config.losses`` switches on (``self``, ``desc``, ``adv``)."""
    total = parts["self"]
    if config.descriptor_term:
        total = total + config.lambda_desc * parts["desc"]
    if config.adversarial:
        total = total + config.lambda_adv * parts["adv"]
    return total
