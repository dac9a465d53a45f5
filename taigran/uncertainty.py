"""Uncertainties for the strain experiment: a time average's standard error, and Eq. 15 with an interval.

Two pieces, both on plain NumPy arrays:

* :func:`batch_means` averages one correlated time series (the end force F of a system that
  has not settled) and gives the standard error of that average by **batch means**: the
  series is cut into ``n_batches`` contiguous batches and the spread of the batch averages
  gives the error. Batch means is used rather than an integrated autocorrelation time
  because the strips are underdamped: F oscillates, its autocorrelation function swings
  negative and a windowed sum of it is fragile on ~100 samples, while batch means only
  needs each batch to be longer than the correlation time, which it checks (the lag-1
  correlation of the batch averages, ``batch_corr``; near 0 when the batches are long enough).
  A slow drift (a system still relaxing) shows as spread between batches, so it widens the
  error instead of hiding.

* :func:`fit_with_interval` fits Eq. 15 (:func:`taigran.analysis.fit_modulus`, reused) and
  attaches an interval. Eq. 15 regresses L on F, so noise in F drives its Y1 towards
  +-infinity (it is (L0/A0) dF/dL / r^2); the interval is therefore built on the quantity Eq. 15
  estimates in the noiseless limit, Y1 = (L0/A0) dF/dL, from fit_modulus's least-squares slope
  dF/dL with its error propagated from the F errors sigma_k (L exact; any sizes of sigma_k). A fit whose slope interval
  (95% by default) includes zero is *undetermined*: Y1 is None with the interval and a reason,
  never a huge number.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .analysis import fit_modulus
from .errors import InputError

Z68 = 1.0  # two-sided 68.27%: one standard error
Z95 = 1.959963984540054  # two-sided 95%
DEFAULT_BATCHES = 10


@dataclass(frozen=True)
class SeriesStats:
    """One time series: its average with the batch-means standard error, and its spread."""

    mean: float
    se: float  # standard error of ``mean`` (batch means)
    std: float  # standard deviation of one sample: the error of a single snapshot (the final F)
    last: float  # the final sample
    n: int  # samples used (a multiple of n_batches; the earliest are dropped)
    n_batches: int
    batch_corr: float | None  # lag-1 correlation of the batch averages (None with < 3 batches)

    def to_dict(self) -> dict:
        return asdict(self)


def batch_means(x, n_batches: int = DEFAULT_BATCHES) -> SeriesStats:
    """The mean of ``x`` and its standard error by batch means (see the module docstring).

    The series is cut into ``n_batches`` equal contiguous batches; when its length is not a
    multiple, the earliest samples are dropped (the latest are the most relaxed). The error is
    ``std(batch averages, ddof=1) / sqrt(n_batches)``, which has ``n_batches - 1`` degrees of
    freedom: 5-10 batches trade the error's own noise against the batches' length.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise InputError("series", x.shape, "a 1-D series")
    if n_batches < 2:
        raise InputError("n_batches", n_batches, "at least 2 batches")
    if x.size < n_batches:
        raise InputError("series", int(x.size), f"at least n_batches = {n_batches} samples")
    if not np.all(np.isfinite(x)):
        raise InputError("series", "non-finite values", "finite samples")
    m = x.size // n_batches
    used = x[x.size - m * n_batches :]
    batches = used.reshape(n_batches, m).mean(axis=1)
    mean = float(batches.mean())
    se = float(batches.std(ddof=1) / math.sqrt(n_batches))
    corr = None
    if n_batches >= 3:
        d = batches - mean
        den = float(np.sum(d * d))
        corr = float(np.sum(d[1:] * d[:-1]) / den) if den > 0 else 0.0
    std = float(used.std(ddof=1)) if used.size > 1 else 0.0
    return SeriesStats(mean, se, std, float(x[-1]), int(used.size), int(n_batches), corr)


@dataclass(frozen=True)
class ModulusInterval:
    """Eq. 15 with an interval on Y1 = (L0/A0) dF/dL (the quantity Eq. 15 estimates without noise).

    ``Y1`` is Eq. 15 (:func:`taigran.analysis.fit_modulus`) on the given F, or None when the
    fit is undetermined (``reason`` says why); ``Y1_slope`` is (L0/A0) times fit_modulus's
    least-squares slope dF/dL, the centre of the intervals. Where noise is small the two agree
    (Eq. 15 = Y1_slope / r^2).
    """

    Y1: float | None
    Y1_slope: float | None
    interval_68: tuple[float, float]
    interval_95: tuple[float, float]
    slope: float  # least-squares dF/dL (= fit_modulus's slope)
    slope_se: float  # propagated from the F errors (or from the scatter, where ``note`` says so)
    determined: bool
    reason: str | None  # why Y1 is None
    chi2: float  # of the points about the line; ~ n_points - 2 when it fits within the errors
    p_value: float | None  # P(chi2 this large | a line within the errors); None with 2 points
    note: str | None  # the line misses the points: the error from their scatter
    n_points: int
    L0: float
    A0: float
    level: float  # the interval that decides "determined"
    eq15: dict  # fit_modulus(...).to_dict(): Eq. 15 as the report defines it, noise and all

    def to_dict(self) -> dict:
        d = asdict(self)
        d["interval_68"] = list(self.interval_68)
        d["interval_95"] = list(self.interval_95)
        return d


def chi2_sf(x: float, dof: int) -> float:
    """P(chi^2_dof > x) for an integer dof >= 1 (closed forms; no SciPy)."""
    if x <= 0:
        return 1.0
    h = x / 2
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, dof // 2):
            term *= h / i
            total += term
        return math.exp(-h) * total
    total = math.erfc(math.sqrt(h))
    term = math.sqrt(2 * x / math.pi) * math.exp(-h)  # the i = 1 term: x^(1/2) sqrt(2/pi) e^(-x/2)
    for i in range(1, (dof - 1) // 2 + 1):
        total += term
        term *= x / (2 * i + 1)
    return total


def slope_error(L, F, sigma) -> tuple[float, float, float]:
    """The least-squares slope dF/dL (fit_modulus's ``slope``), its standard error from the F errors
    ``sigma`` (L exact), and the chi^2 of the points about that line: (b, se(b), chi2).

    se(b)^2 = sum (L - <L>)^2 sigma^2 / (sum (L - <L>)^2)^2, exact for independent errors of
    any sizes; chi2 = sum (residual / sigma)^2 (0 where every sigma is 0; a zero sigma among
    others takes the smallest positive one).
    """
    L = np.asarray(L, dtype=float)
    F = np.asarray(F, dtype=float)
    s = np.asarray(sigma, dtype=float)
    if not (L.shape == F.shape == s.shape and L.ndim == 1):
        raise InputError("F(L)", (L.shape, F.shape, s.shape), "three 1-D arrays of equal length")
    if not np.all(np.isfinite(s)) or np.any(s < 0):
        raise InputError("sigma", s.tolist(), "finite standard errors >= 0")
    dL = L - L.mean()
    sxx = float(np.sum(dL * dL))
    b = float(np.sum(dL * (F - F.mean())) / sxx)
    se = math.sqrt(float(np.sum(dL * dL * s * s))) / sxx
    if not np.any(s > 0):
        return b, se, 0.0
    s = np.where(s > 0, s, s[s > 0].min())
    resid = F - F.mean() - b * dL
    return b, se, float(np.sum((resid / s) ** 2))


def fit_with_interval(L, F, sigma, L0: float, A0: float, level: float = 0.95,
                      misfit_p: float | None = 0.01) -> ModulusInterval:  # fmt: skip
    """Eq. 15 on (L, F) with intervals of Y1 = (L0/A0) dF/dL from the F errors ``sigma``.

    The slope is the least-squares dF/dL of :func:`taigran.analysis.fit_modulus` (its
    ``slope``), with its error propagated from ``sigma``: the standard error of each F (the
    batch-means error of a time average, or the series' spread for a single snapshot).
    ``level`` (0.68 or 0.95) picks the interval that decides: one that includes zero makes the
    fit undetermined (Y1 None). Where the points miss the line by more than their errors
    (chi^2 with n - 2 degrees of freedom beyond its ``misfit_p`` tail; None: never) F(L) is not
    linear within the noise (a kink in the window, a drift); the slope error is then the larger of
    the propagated one and the ordinary least-squares one from the points' scatter (equal sigma:
    the Birge ratio) and ``note`` says so. Where the line is right, that (1% of fits) lifts the
    68% interval's coverage a little above 0.68 (exactly 0.68 with ``misfit_p=None``).
    """
    if level not in (0.68, 0.95):
        raise InputError("level", level, "0.68 or 0.95")
    L = np.asarray(L, dtype=float)
    F = np.asarray(F, dtype=float)
    eq15 = fit_modulus(L, F, L0, A0)  # validates L and F (shapes, finite, two distinct lengths)
    b, se, chi2 = slope_error(L, F, sigma)
    dof = int(L.size) - 2
    p = chi2_sf(chi2, dof) if dof > 0 and se > 0 else None
    note = None
    if p is not None and misfit_p is not None and p < misfit_p:
        dL = L - L.mean()
        resid = F - F.mean() - b * dL
        se_scatter = math.sqrt(float(np.sum(resid * resid)) / (dof * float(np.sum(dL * dL))))
        note = (
            f"the points miss the line by more than their errors (chi2 = {chi2:.3g} on {dof} dof, "
            f"p = {p:.2g}): F(L) is not linear within the noise; the slope error is the larger of the "
            f"propagated one ({se:.3g}) and the one from the points' scatter ({se_scatter:.3g})"
        )
        se = max(se, se_scatter)
    scale = L0 / A0
    iv68 = (scale * (b - Z68 * se), scale * (b + Z68 * se))
    iv95 = (scale * (b - Z95 * se), scale * (b + Z95 * se))
    lo, hi = iv95 if level == 0.95 else iv68
    reason = None
    if eq15.Y1 is None:
        reason = "F does not vary with L: Eq. 15 has no finite value"
    elif lo <= 0.0 <= hi:
        reason = (
            f"the {level:.0%} interval of (L0/A0) dF/dL, [{lo:.4g}, {hi:.4g}], includes 0: "
            "F does not vary with L beyond its noise"
        )
    determined = reason is None
    return ModulusInterval(
        Y1=eq15.Y1 if determined else None,
        Y1_slope=scale * b if determined else None,
        interval_68=tuple(float(v) for v in iv68),
        interval_95=tuple(float(v) for v in iv95),
        slope=b,
        slope_se=se,
        determined=determined,
        reason=reason,
        chi2=chi2,
        p_value=p,
        note=note,
        n_points=int(L.size),
        L0=float(L0),
        A0=float(A0),
        level=level,
        eq15=eq15.to_dict(),
    )


def fit_series(L, series, L0: float, A0: float, n_batches: int = DEFAULT_BATCHES, use: str = "mean",
               level: float = 0.95) -> ModulusInterval:  # fmt: skip
    """Eq. 15 with an interval from one F time series per length.

    ``use = "mean"``: F_k the time average with its batch-means error; ``"last"``: F_k the final
    sample (the paper mode's F today) with the spread of one sample as its error.
    """
    if use not in ("mean", "last"):
        raise InputError("use", use, '"mean" or "last"')
    stats = [batch_means(x, n_batches) for x in series]
    F = [s.mean if use == "mean" else s.last for s in stats]
    sigma = [s.se if use == "mean" else s.std for s in stats]
    return fit_with_interval(L, F, sigma, L0, A0, level)


__all__ = ["ModulusInterval", "SeriesStats", "batch_means", "fit_series", "chi2_sf", "fit_with_interval", "slope_error"]
