"""F(L) regression and the modulus of Eq. 15."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import InputError

A0_PER_D2 = 2.5  # the paper's cross-section A0 ~ 2.5 D^2


@dataclass(frozen=True)
class ModulusFit:
    """Eq. 15 and the plain F(L) line through the same points.

    ``Y1 = (L0 / A0) sum (F - <F>)^2 / sum (F - <F>)(L - <L>)`` regresses L on F
    (Eq. 14); ``slope`` and ``intercept`` are the least-squares line F = slope L + intercept.
    F is the tension (positive when the strip pulls its ends inwards).
    """

    Y1: float | None
    slope: float
    intercept: float
    r2: float
    L0: float
    A0: float
    n_points: int

    def to_dict(self) -> dict:
        return asdict(self)


def check_lengths(L) -> None:
    """A modulus needs at least two distinct lengths."""
    if np.unique(np.asarray(L, dtype=float)).size < 2:
        raise InputError("protocol.strains", list(L), "at least two distinct lengths to fit a modulus")


def fit_modulus(L, F, L0: float, A0: float) -> ModulusFit:
    """Fit F(L); refuse fewer than two distinct lengths."""
    L = np.asarray(L, dtype=float)
    F = np.asarray(F, dtype=float)
    if L.shape != F.shape or L.ndim != 1:
        raise InputError("F(L)", (L.shape, F.shape), "two 1-D arrays of equal length")
    if not (np.all(np.isfinite(L)) and np.all(np.isfinite(F))):
        raise InputError("F(L)", "non-finite values", "finite lengths and forces")
    check_lengths(L)
    dL = L - L.mean()
    dF = F - F.mean()
    sxy = float(np.sum(dF * dL))
    sxx = float(np.sum(dL * dL))
    syy = float(np.sum(dF * dF))
    slope = sxy / sxx
    intercept = float(F.mean() - slope * L.mean())
    r2 = sxy * sxy / (sxx * syy) if syy > 0 else 1.0
    # F does not vary with L: no finite modulus follows from Eq. 15.
    Y1 = (L0 / A0) * syy / sxy if sxy != 0 else None
    return ModulusFit(Y1=Y1, slope=slope, intercept=intercept, r2=r2, L0=L0, A0=A0, n_points=int(L.size))
