"""Figures from results (matplotlib, no display needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
        xs = np.linspace(L[sel].min(), L[sel].max(), 50)
        ax.plot(
            xs,
            fit["slope"] * xs + fit["intercept"],
            "-",
            color=color,
            label=f"{fit['config']}  C={fit['C']:.3f}  Y1={y1}",
        )
    ax.axvline(result.L0, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("L (end-column distance, D)")
    ax.set_ylabel("F (tension on the end columns)")
    ax.set_title(f"F(L), settle mode '{result.settle_mode}'")
    ax.ticklabel_format(useOffset=False)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
