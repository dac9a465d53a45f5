"""Instructions per step of the grains layout's step kernel, counted by valgrind (not timed).

Timings on a shared virtual machine wander by more than a few percent; instruction counts do
not. For each tree given (a checkout of taigran; default this one) this runs, under
``valgrind --tool=callgrind``, a ~1,000-grain block (cutoff 2.5 D, Gear-5, one thread) with and
without ``--launches`` launches of its 4-step kernel, and prints the difference per step.

    python benchmarks/step_instructions.py [TREE ...] [--launches 50]

Needs Debian's valgrind and a warm kernel cache in each tree (it runs each workload once
natively first, so that valgrind does not count compilation).
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

WORKLOAD = """
import sys
import numpy as np
import taigran
taigran.backend.init(arch="cpu", precision="f64", threads=1)
try:
    from taigran.engine import LargeSimulation, SystemSpec
except ImportError:  # trees from before the engine package
    from taigran.large import LargeSimulation
    from taigran.simulation import SystemSpec
from taigran.lattice import Lattice
lat = Lattice(40, 26, 1.0)
rng = np.random.default_rng(0)
types = np.zeros(lat.n, np.int32)
types[rng.choice(lat.n, lat.n // 5, replace=False)] = 2
sim = LargeSimulation([SystemSpec(lat.positions * (1 - 2e-4), types, taigran.Model(cutoff=2.5))], dt=1e-3)
sim.advance(8)
sim._ensure_list(predicted=True)
for _ in range(int(sys.argv[1])):
    sim._run(sim.nl.nbr, 4)
"""


def count(tree: Path, launches: int, script: Path) -> int:
    env = {**os.environ, "PYTHONPATH": str(tree), "TAIGRAN_CACHE_DIR": str(tree / ".ticache"),
           "TI_SKIP_VERSION_CHECK": "ON"}  # fmt: skip
    subprocess.run([sys.executable, str(script), str(launches)], env=env, check=True, capture_output=True)
    with tempfile.TemporaryDirectory() as tmp:
        p = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg.out", sys.executable, str(script),
             str(launches)],
            env=env, capture_output=True, text=True, check=True,
        )  # fmt: skip
    return int(re.search(r"Collected : (\d+)", p.stderr).group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="*", default=[str(ROOT)], help="checkouts of taigran (default: this one)")
    ap.add_argument("--launches", type=int, default=50, help="4-step kernel launches counted (default 50)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "workload.py"
        script.write_text(WORKLOAD)
        for tree in map(Path, args.trees):
            per_step = (count(tree, args.launches, script) - count(tree, 0, script)) / (4 * args.launches)
            print(f"{tree}: {per_step:,.0f} instructions a step (~1,000-grain block, grains layout)")


if __name__ == "__main__":
    main()
