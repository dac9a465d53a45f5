"""Draw one settled block (the README's picture): python benchmarks/block_picture.py --columns 140 --rows 72."""

import argparse

import taigran
from taigran import render
from taigran.engine import LargeFire
from taigran.model import contact_time
from taigran.protocols import make_engine, strain_systems


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--columns", type=int, default=140)
    p.add_argument("--rows", type=int, default=72)
    p.add_argument("--strain", type=float, default=-1e-4)
    p.add_argument("--out", default="docs/block.png")
    a = p.parse_args()
    scene = taigran.load_scene(
        "block", {"assembly.columns": a.columns, "assembly.rows": a.rows, "protocol.strains": [a.strain, 0.0]}
    )
    taigran.backend.init()
    _, specs = strain_systems(scene)
    sim = make_engine(scene, specs[:1])
    LargeFire(sim, dt_start=1e-2, dt_max=contact_time(scene.model) / 10).run(max_iter=10**6, force_tol=1e-7)
    d = sim.diagnostics()
    F = (d.f_left[0] - d.f_right[0]) / 2
    info = f"strain = {a.strain:g}  F = {F:.5g}  residual = {d.residual[0]:.2e}"
    render.render_png(
        a.out, sim.positions()[0], sim.st.diam.to_numpy()[0], sim.st.gtype.to_numpy()[0],
        sim.st.end.to_numpy()[0], info=f"{sim.N} grains, settled (FIRE)  " + info, size=(1200, 640),
    )  # fmt: skip
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
