"""What one trajectory frame costs: ms and MB per frame, each format, the strip and a 10^5-grain block.

    python benchmarks/trajectory_cost.py            # 15-grain strip and a 100,000-grain block
    python benchmarks/trajectory_cost.py --quick    # 15 grains and 2,000 (seconds; for the tests)
    python benchmarks/trajectory_cost.py --picture DIR/grains_00000.vtu   # docs/trajectory.png

Each frame is one call of the observer (``TrajectoryWriter``) as the driver makes it: reading the
engine (positions, velocities, forces, the force network from ``Engine.pair_forces``) and writing
the files (vtu: the grains' .vtu, the .vtu network and both .pvd indexes). One MD step is timed on the same
engine for scale (the strip: 1000 steps in one call; the block: one step per call, as a chunk
boundary costs): a frame every M steps adds (frame ms) / (M x step ms) to the run. The best of
``--repeats`` frames is reported, and the read alone (``read_frame``, the grain constants kept
as the writer keeps them) beside it. The vtu figures in benchmarks/RESULTS.md were measured with raw
appended data (and a .vtp network), before 2026-12-23; the inline base64 written now is about 4/3 of
that size.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import _common  # noqa: E402
import numpy as np  # noqa: E402
from _common import best_of  # noqa: E402

import taigran  # noqa: E402
from taigran.engine import GrainsEngine, Simulation  # noqa: E402
from taigran.model import Model  # noqa: E402
from taigran.observers import Progress  # noqa: E402
from taigran.observers.trajectory import FORMATS, TrajectoryWriter, grain_constants, read_frame  # noqa: E402

CUTOFF = 2.5  # the block scene's binding cutoff (diameters): the grains engine
DT = 1e-3


def build(n: int):
    """The paper's 15-grain strip (n = 15) or an all-adhesive block of about n grains, a few steps in."""
    if n == 15:
        sim = Simulation([_common.strip_spec()], dt=DT)
    else:
        lat = _common.block_lattice(n)
        sim = GrainsEngine([_common.block_spec(lat, Model())], dt=DT, cutoff=CUTOFF, energy_guard=None)
    sim.advance(8)  # compile the step kernel; the state moves off the lattice
    return sim


def frame_cost(sim, fmt: str, repeats: int, folder: Path) -> dict:
    """Best seconds of one frame (read + write) and the bytes one frame leaves on disk."""
    writer = TrajectoryWriter(folder / fmt, fmt, system=0)
    count = [0]

    def one() -> None:
        count[0] += 1  # a new step each call, so every call writes a frame
        writer(sim, Progress(step=count[0], max_steps=0, done=0, total=1, elapsed=0.0, steps=[count[0]]))

    one()  # first call: compiles the pair-force kernel and imports pyevtk
    seconds = best_of(one, repeats)
    k = len(writer.paths) - 1
    files = [writer.paths[k]] + ([writer.networks[k]] + [writer.directory / "grains.pvd"] if fmt == "vtu" else [])
    files += [writer.directory / "network.pvd"] if fmt == "vtu" else []
    size = sum(p.stat().st_size for p in files)
    return {"ms": 1e3 * seconds, "MB": size / 1e6, "pairs": len(read_frame(sim, [0]).i)}


def picture(vtu: str, out: str) -> None:
    """A frame read back with meshio (as any VTK reader would), grains to scale coloured by type."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio
    from matplotlib.collections import EllipseCollection

    from taigran.render import TYPE_COLORS, TYPE_LABELS

    m = meshio.read(vtu)
    xy = m.points[:, :2]
    d = np.asarray(m.point_data["diameter"]).ravel()
    types = np.asarray(m.point_data["type"]).ravel()
    colors = [f"#{TYPE_COLORS[int(t)]:06x}" for t in types]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=100)
    ax.add_collection(EllipseCollection(d, d, 0, units="xy", offsets=xy, offset_transform=ax.transData,
                                        facecolors=colors, edgecolors="#303030", linewidths=0.3))  # fmt: skip
    for t, label in TYPE_LABELS.items():
        ax.scatter([], [], s=40, color=f"#{TYPE_COLORS[t]:06x}", label=label)
    ax.set_xlim(xy[:, 0].min() - d.max(), xy[:, 0].max() + d.max())
    ax.set_ylim(xy[:, 1].min() - d.max(), xy[:, 1].max() + d.max())
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=3, frameon=False, fontsize=9)
    ax.set_title(f"{Path(vtu).name} read back with meshio: {len(xy)} grains by type", fontsize=10)
    fig.savefig(out, bbox_inches="tight")
    print(f"wrote {out}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="15 and 2,000 grains, 2 repeats")
    p.add_argument("--sizes", type=int, nargs="+", help="grain counts (15: the strip; default 15 100000)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", help="keep the frames in this folder (default: a temporary one, removed)")
    p.add_argument("--picture", metavar="VTU", help="instead: draw this .vtu frame into --png")
    p.add_argument("--png", default=str(ROOT / "docs" / "trajectory.png"))
    a = p.parse_args()
    if a.picture:
        return picture(a.picture, a.png)
    sizes = a.sizes or ([15, 2000] if a.quick else [15, 100_000])
    repeats = 2 if a.quick else a.repeats
    taigran.backend.init(arch="cpu", precision="f64")
    prov = _common.provenance(versions=False)
    folder = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="taigran-traj-"))
    print(f"# {' '.join(prov['command'])}\n# {prov['date']}, {prov['machine']}, commit {prov['commit']}")
    print(
        "| grains | pairs in network | MD step (ms) | read (ms) | " + " | ".join(f"{f} ms, MB" for f in FORMATS) + " |"
    )
    print("|---:|---:|---:|---:|" + "---:|" * len(FORMATS))
    try:
        for n in sizes:
            sim = build(n)
            step_ms = 1e3 * best_of(lambda s=sim: s.advance(1), repeats) if n > 15 else 1e3 * best_of(
                lambda s=sim: s.advance(1000), repeats) / 1000  # fmt: skip
            constants = grain_constants(sim)  # as the writer keeps them between frames
            read_ms = 1e3 * best_of(lambda s=sim, c=constants: read_frame(s, [0], constants=c), repeats)
            rows = {f: frame_cost(sim, f, repeats, folder / str(n)) for f in FORMATS}
            cells = " | ".join(f"{r['ms']:.3g}, {r['MB']:.3g}" for r in rows.values())
            print(f"| {sim.N:,} | {rows['vtu']['pairs']:,} | {step_ms:.3g} | {read_ms:.3g} | {cells} |", flush=True)
    finally:
        if not a.out:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
