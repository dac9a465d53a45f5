"""The oblique impact of two discs with friction against the rigid-body theory (Chung & Ooi 2011, tests 6-7):
the contact points' tangential velocity after and each disc's spin after, normalised by mu (1 + e_n) v_n,
against the normalised incidence psi_in = tan(angle) / (mu (1 + e_n)).

Rigid discs slide throughout above psi_in = 1 + 1 / kappa (3 for a disc) and leave with psi_in - 3; below it
they end rolling (``taigran.physics.contact.tangential.rigid_oblique_rebound``). A compliant contact (the
tangential spring k_t) sticks and turns the velocity back there (psi_out < 0, Maw et al. 1976); on the sliding
branch it follows the rigid line as the contact stiffens. The collide scene, Verlet, no dashpot, mu = 0.3, a
soft (k_r = 50, k_t = 20, dt = 1e-3) and a stiff (k_r = 5e4, k_t = 2e4, dt = 1e-4) contact.

    python benchmarks/oblique_impact.py            # ~30 s: 24 angles x 2 stiffnesses; writes docs/oblique_impact.png
    python benchmarks/oblique_impact.py --quick    # seconds: 6 angles, no figure in docs/

Writes benchmarks/out/oblique_impact/oblique_impact.json (every point, the worst miss on the sliding branch).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import provenance  # noqa: E402

import taigran  # noqa: E402
from taigran.physics.contact.tangential import rigid_oblique_rebound, rigid_oblique_spin  # noqa: E402

OUT = HERE / "out" / "oblique_impact"
FIGURE = HERE.parent / "docs" / "oblique_impact.png"
MU = 0.3
CONTACTS = {"soft": (50.0, 20.0, 1e-3), "stiff": (5e4, 2e4, 1e-4)}
PSI_MAX = 10.0  # the figure's range of psi_in (grazing angles beyond it: in the JSON)


def impact(angle: float, k_r: float, k_t: float, dt: float) -> dict:
    """One collide run (one phase) and its normalised numbers."""
    sets = {"protocol.angle": angle, "protocol.phases": 1, "integrator.scheme": "verlet", "integrator.dt": dt,
            "model.k_r": k_r, "model.k_v": 0.0, "model.tangential": "linear_history", "model.k_t": k_t,
            "model.mu": MU}  # fmt: skip
    scene = taigran.load_scene("collide", [f"{k}={v}" for k, v in sets.items()])
    r = taigran.run_scene(scene, write=False).result
    radius = 0.5 * scene.model.diameter
    a = math.radians(angle)
    v_n = math.cos(a)  # approach speed 1: normal and tangential parts at first touch
    scale = MU * (1.0 + r.restitution) * v_n
    v_t_after = -r.restitution_tangential * math.sin(a)  # the contact points' relative v_t after (collide's e_t)
    kappa_factor = scene.model.inertia_factor
    psi_in = math.sin(a) / scale
    return {"angle": angle, "e_n": r.restitution, "psi_in": psi_in, "psi_out": v_t_after / scale,
            "spin": radius * r.omega_after[0] / scale, "rigid_psi_out": rigid_oblique_rebound(psi_in, kappa_factor),
            "rigid_spin": rigid_oblique_spin(psi_in, kappa_factor)}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 angles; the figure goes to the output folder only")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    angles = [5.0, 20.0, 40.0, 60.0, 75.0, 85.0] if args.quick else list(np.linspace(2.0, 86.0, 24))
    taigran.backend.ensure()  # the CPU in float64, unless the caller (a test) has initialised Taichi already
    rows = {name: [impact(float(a), *c) for a in angles] for name, c in CONTACTS.items()}
    sliding = {name: [r for r in rs if r["rigid_psi_out"] > 0.5] for name, rs in rows.items()}
    miss = {name: max((abs(r["psi_out"] - r["rigid_psi_out"]) for r in rs), default=math.nan)
            for name, rs in sliding.items()}  # fmt: skip
    spin_miss = {name: max((abs(r["spin"] - r["rigid_spin"]) for r in rs), default=math.nan)
                 for name, rs in sliding.items()}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    result = {"mu": MU, "contacts": {k: dict(zip(("k_r", "k_t", "dt"), v, strict=True)) for k, v in CONTACTS.items()},
              "rows": rows, "sliding_branch_miss": miss, "sliding_branch_spin_miss": spin_miss,
              "provenance": provenance()}  # fmt: skip
    (args.out / "oblique_impact.json").write_text(json.dumps(result, indent=1))
    figure = args.out / "oblique_impact.png" if args.quick else FIGURE
    _plot(rows, figure)
    for name in CONTACTS:
        print(f"{name}: sliding branch (psi_in > 3.5), max |psi_out - rigid| {miss[name]:.3g}, "
              f"max |spin - rigid| {spin_miss[name]:.3g}")  # fmt: skip
    print(f"figure: {figure}")
    return 0


def _plot(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    grid = np.linspace(0.0, PSI_MAX, 200)
    ax1.plot(grid, [rigid_oblique_rebound(p, 1 / 8) for p in grid], "k-", lw=1, label="rigid discs")
    ax2.plot(grid, [rigid_oblique_spin(p, 1 / 8) for p in grid], "k-", lw=1, label="rigid discs")
    for (name, rs), marker in zip(rows.items(), ("o", "x"), strict=False):
        k_r, k_t, _ = CONTACTS[name]
        label = f"taigran, k_r = {k_r:g}, k_t = {k_t:g}"
        ax1.plot([r["psi_in"] for r in rs], [r["psi_out"] for r in rs], marker, ms=4, mfc="none", label=label)
        ax2.plot([r["psi_in"] for r in rs], [r["spin"] for r in rs], marker, ms=4, mfc="none", label=label)
    ax1.set_xlabel("psi_in = v_t / (mu (1 + e_n) v_n), before")
    ax1.set_ylabel("psi_out: the contact points' v_t after, same units")
    ax2.set_xlabel("psi_in")
    ax2.set_ylabel("R omega after / (mu (1 + e_n) v_n)")
    ax1.set_ylim(-3.0, PSI_MAX - 2.0)
    ax2.set_ylim(0.0, 1.1)
    for ax in (ax1, ax2):
        ax.set_xlim(0.0, PSI_MAX)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Two discs, oblique impact, mu = {MU:g}, no dashpot (Chung & Ooi 2011, tests 6-7)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


if __name__ == "__main__":
    sys.exit(main())
