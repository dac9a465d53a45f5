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


def centred_sums(L, F) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """sum dL^2, sum dF dL and sum dF^2 along the last axis, dL = L - <L> and dF = F - <F>."""
    dL = L - L.mean(axis=-1, keepdims=True)
    dF = F - F.mean(axis=-1, keepdims=True)
    return np.sum(dL * dL, axis=-1), np.sum(dF * dL, axis=-1), np.sum(dF * dF, axis=-1)


def eq15(L, F, L0: float, A0: float) -> np.ndarray:
    """Y1 of Eq. 15 along the last axis of ``L`` and ``F`` (any leading shape, no checks): NaN where F does not
    vary with L (no finite modulus follows)."""
    _, sxy, syy = centred_sums(np.asarray(L, dtype=float), np.asarray(F, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(sxy != 0, (L0 / A0) * syy / sxy, np.nan)


def fit_modulus(L, F, L0: float, A0: float) -> ModulusFit:
    """Fit F(L); refuse fewer than two distinct lengths."""
    L = np.asarray(L, dtype=float)
    F = np.asarray(F, dtype=float)
    if L.shape != F.shape or L.ndim != 1:
        raise InputError("F(L)", (L.shape, F.shape), "two 1-D arrays of equal length")
    if not (np.all(np.isfinite(L)) and np.all(np.isfinite(F))):
        raise InputError("F(L)", "non-finite values", "finite lengths and forces")
    check_lengths(L)
    sxx, sxy, syy = (float(v) for v in centred_sums(L, F))
    slope = sxy / sxx
    intercept = float(F.mean() - slope * L.mean())
    r2 = sxy * sxy / (sxx * syy) if syy > 0 else 1.0
    y1 = float(eq15(L, F, L0, A0))
    return ModulusFit(Y1=None if np.isnan(y1) else y1, slope=slope, intercept=intercept, r2=r2, L0=L0, A0=A0,
                      n_points=int(L.size))  # fmt: skip


def count_contacts(positions, diameter: float, slack: float = 0.0) -> int:
    """Pairs of grains closer than ``diameter (1 + slack)``: the discs that overlap (or touch, with slack).

    ``positions`` is one system's (N, 2) array of monodisperse discs. With ``slack = 0`` this is the
    number of contacts that carry a contact force (overlap > 0); the lattice's nearest neighbours are
    exactly D apart, so ``count_contacts(lattice.positions, D, 1e-9)`` counts the lattice's bonds.
    """
    x = np.asarray(positions, dtype=float)
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    i, j = np.triu_indices(len(x), k=1)
    return int(np.count_nonzero(d[i, j] < diameter * (1.0 + slack)))


def window_regime(L, F, contacts, n_bonds: int, kink_tol: float) -> dict:
    """Whether a strain window stays in one regime of F(L), or crosses a kink.

    Two signs of a regime change across the window, either one flags it:
    (a) the number of contacts changes between the window's settled states;
    (b) the slope dF/dL between consecutive lengths (sorted by L) changes by more than ``kink_tol``
    relative: |d_{k+1} - d_k| / max(|d_k|, |d_{k+1}|).
    A window in one regime is "contact" when every lattice bond (``n_bonds``) is in contact,
    "gap" when some bond has opened. ``contacts`` may be None (not counted): then only (b) applies
    and the regime is "one regime" when it passes.
    """
    L = np.asarray(L, dtype=float)
    F = np.asarray(F, dtype=float)
    order = np.argsort(L, kind="stable")
    L, F = L[order], F[order]
    out: dict = {}
    slopes = np.diff(F) / np.diff(L) if L.size > 1 else np.zeros(0)
    slopes = slopes[np.isfinite(slopes)]
    changes = [abs(b - a) / max(abs(a), abs(b), 1e-300) for a, b in zip(slopes[:-1], slopes[1:], strict=True)]
    change = max(changes, default=0.0)
    out["slopes"] = slopes.tolist()
    out["slope_change"] = change
    reasons = []
    if contacts is not None:
        c = [int(x) for x in np.asarray(contacts)[order]]
        out["contacts"] = c
        out["lattice_bonds"] = int(n_bonds)
        if min(c) != max(c):
            reasons.append(f"contacts {c[0]} -> {c[-1]}" if c[0] != c[-1] else f"contacts {min(c)}..{max(c)}")
    if change > kink_tol:
        k = int(np.argmax(changes))
        reasons.append(
            f"slope dF/dL {slopes[k]:.4g} -> {slopes[k + 1]:.4g}, change {change:.2g} > kink_tol {kink_tol:g}"
        )
    out["crosses_kink"] = bool(reasons)
    if reasons:
        out["regime"] = "crosses a kink (" + "; ".join(reasons) + ")"
    elif contacts is None:
        out["regime"] = "one regime"
    else:
        out["regime"] = "contact" if min(out["contacts"]) >= n_bonds else "gap"
    return out
