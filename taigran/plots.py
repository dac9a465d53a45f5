"""Figures from results (matplotlib, no display needed).

A figure is an optional output: every number it shows is in results.json and the protocol's CSV.
``save_figure`` writes one atomically and turns a failed write into a warning naming the file, so
a plot that cannot be written (a full disk, ``ulimit -f``) never makes a run's whole results lost.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import io  # noqa: E402


class FigureNotWritten(UserWarning):
    """A figure could not be written; the run's data (results.json, its CSV files) stands."""


def save_figure(fig, path) -> bool:
    """Write ``fig`` to ``path`` (atomically: a failed write leaves no partial file) and close it.

    False, with a FigureNotWritten warning naming the file and why, when the file cannot be written.
    """
    path = Path(path)
    try:
        with io.atomic_open(path, "wb") as fh:
            fig.savefig(fh, format=path.suffix.lstrip(".") or "png")
        return True
    except OSError as exc:
        why = exc.strerror or str(exc) or type(exc).__name__
        warnings.warn(
            f"could not write the plot {path} ({why}); the run's data stands (results.json and the CSV files)",
            FigureNotWritten,
            stacklevel=2,
        )
        return False
    finally:
        plt.close(fig)


def plot_f_of_l(result, path) -> None:
    """The settled F(L) points and the fitted line of each configuration, Y1 in the legend."""
    fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
    L = np.array(result.L)
    F = np.array(result.F)
    cfgs = np.array(result.system_config)
    settled = np.array(result.settled)
    for k, fit in enumerate(result.fits):
        sel = cfgs == fit["config"]
        color = f"C{k % 10}"
        y1 = "undefined" if fit["Y1"] is None else f"{fit['Y1']:.4g}"
        ax.plot(L[sel & settled], F[sel & settled], "o", color=color)
        if np.any(sel & ~settled):
            ax.plot(L[sel & ~settled], F[sel & ~settled], "x", color=color, label="not settled")
        if fit["slope"] is None:  # too few finite points (diverged systems) for a line
            continue
        xs = np.linspace(L[sel].min(), L[sel].max(), 50)
        ax.plot(
            xs,
            fit["slope"] * xs + fit["intercept"],
            "-",
            color=color,
            label=f"{fit['config'][:24]}  C={fit['C']:.3f}  Y1={y1}",
        )
    ax.axvline(result.L0, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("L (end-column distance, D)")
    ax.set_ylabel("F (tension on the end columns)")
    ax.set_title(f"F(L), settle mode '{result.settle_mode}'")
    ax.ticklabel_format(useOffset=False)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def _rows_by_ratio(rows):
    out = {}
    for r in rows:
        out.setdefault(r["k_ratio"], []).append(r)
    return out


def plot_y1_vs_c(result, path) -> None:
    """Y1 against C, one curve per k1/k2 ratio; settled solid, paper mode (t = 50) dashed."""
    fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
    for k, (ratio, rows) in enumerate(sorted(_rows_by_ratio(result.rows).items())):
        rows = sorted(rows, key=lambda r: r["C"])
        C = [r["C"] for r in rows]
        tag = f"k1/k2 = {ratio:g}"
        if "Y1" in rows[0]:
            ax.plot(C, [_num(r["Y1"]) for r in rows], "o-", color=f"C{k}", label=f"{tag}, settled")
        if "Y1_paper" in rows[0]:
            ax.plot(
                C,
                [_num(r["Y1_paper"]) for r in rows],
                "s--",
                color=f"C{k}",
                mfc="none",
                label=f"{tag}, paper (t = 50)",
            )
    ax.set_xlabel("C = N_I / N")
    ax.set_ylabel("Y1 (Eq. 15)")
    ax.set_title("Y1 against interstitial concentration")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def plot_y1_mean_vs_ratio(result, path) -> None:
    """<Y1> over the configurations of each ratio against k1/k2 (log axis)."""
    fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
    groups = sorted(_rows_by_ratio(result.rows).items())
    ratios = [g[0] for g in groups]
    for key, style, label in (("Y1", "o-", "settled"), ("Y1_paper", "s--", "paper (t = 50)")):
        if key in groups[0][1][0]:
            ax.plot(ratios, [np.nanmean([_num(r[key]) for r in rows]) for _, rows in groups], style, label=label)
    ax.set_xscale("log")
    ax.set_xlabel("k1 / k2")
    ax.set_ylabel("<Y1> over the C series")
    ax.set_title("Mean Y1 against the binding ratio")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def plot_degeneracy(result, path) -> None:
    """The distribution of Y1 at each C (strip plot), extremes labelled with their configurations."""
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    rng = np.random.default_rng(0)
    for key, dx, color, label in (
        ("Y1", -0.006, "C0", "settled"),
        ("Y1_paper", 0.006, "C1", "paper (t = 50)"),
    ):
        if key not in result.rows[0]:
            continue
        C = np.array([r["C"] for r in result.rows])
        Y = np.array([_num(r[key]) for r in result.rows])
        ax.plot(C + dx + rng.uniform(-0.004, 0.004, C.size), Y, ".", color=color, alpha=0.6, label=label)
        if key == "Y1":
            for c in np.unique(C):
                sel = np.flatnonzero((C == c) & np.isfinite(Y))
                if sel.size > 1:
                    for k in (sel[np.argmin(Y[sel])], sel[np.argmax(Y[sel])]):
                        ax.annotate(
                            result.rows[k]["config"],
                            (C[k], Y[k]),
                            fontsize=6,
                            xytext=(4, 0),
                            textcoords="offset points",
                        )
    ax.set_xlabel("C = N_I / N")
    ax.set_ylabel("Y1 (Eq. 15)")
    ax.set_title("Degeneracy: every placement of the interstitials")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def _num(v) -> float:
    return float("nan") if v is None else float(v)


REPRODUCTION_FIGURES = {
    "y1_vs_c": plot_y1_vs_c,
    "y1_mean_vs_ratio": plot_y1_mean_vs_ratio,
    "degeneracy": plot_degeneracy,
}
