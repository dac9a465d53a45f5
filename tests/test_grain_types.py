"""A fourth grain type, added the way docs/ARCHITECTURE.md's table says (``model.py`` and ``render.py``), runs in
every loop layout and kernel with its own couplings.

The grain types are a compile-time constant (``model.N_TYPES``, read by the kernels at import), so the test
applies the table's recipe to a copy of the package and runs that copy in a child process with its own kernel
cache: type X, with k_XA = k_XE = k_XI = k_XX = ``k_X`` and its own b. A recipe step that no longer matches the
code fails here, which is the sign that the table's row needs rewriting.
"""

import filecmp
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

PACKAGE = Path(__file__).resolve().parent.parent / "taigran"

# (file, old, new): the recipe, each old text found exactly once
RECIPE = (
    ("model.py", "A, E, I = 0, 1, 2\n", "A, E, I, X = 0, 1, 2, 3\n"),
    ("model.py", 'TYPE_NAMES = ("A", "E", "I")\n', 'TYPE_NAMES = ("A", "E", "I", "X")\n'),
    ("model.py", "    k_EE: float | None = None\n", "    k_EE: float | None = None\n    k_X: float = 0.0\n"),
    ("model.py", "        return k_table(self.k1, self.k2, self.k_ee)\n",
     "        t = k_table(self.k1, self.k2, self.k_ee)\n        t[X, :] = t[:, X] = self.k_X\n        return t\n"),
    ("model.py", 'for name in ("k1", "k2", "k_v"):', 'for name in ("k1", "k2", "k_v", "k_X"):'),
    ("render.py", "from .model import A, E, I\n", "from .model import A, E, I, X\n"),
    ("render.py", "E: 0x9A9A9A, I: 0xEE8433}", "E: 0x9A9A9A, I: 0xEE8433, X: 0x2CA02C}"),
    ("render.py", 'I: "I interstitial"}', 'I: "I interstitial", X: "X filler"}'),
)  # fmt: skip

CHILD = textwrap.dedent(
    """
    import gc, json
    import numpy as np
    import taigran
    from taigran.model import A, I, N_TYPES, X, Model
    import matplotlib.image as mpimg
    from taigran.render import render_png

    assert N_TYPES == 4, N_TYPES
    taigran.backend.init(arch="cpu", precision="f64")
    x0 = np.array([[0.0, 0.0], [0.97, 0.0], [2.2, 0.3], [0.5, 1.4], [1.9, 1.5]])
    types = np.array([X, X, A, I, X], np.int32)
    rng = np.random.default_rng(3)
    k_x = [2e-3 * (1 + b) for b in range(9)]
    model = lambda k: Model(k1=1e-2, k2=1e-5, k_X=k, b=(1, 1, 2, 3), k_v=0.0, cutoff=3.0)  # every pair within 3 D
    specs = [taigran.SystemSpec(x0 + rng.normal(0, 0.02, x0.shape), types, model(k)) for k in k_x]
    makers = {
        "batched": lambda: taigran.Simulation(specs, dt=1e-2, registers=False),
        "registers": lambda: taigran.Simulation(specs, dt=1e-2, kernel="registers"),
        "lanes": lambda: taigran.Simulation(specs, dt=1e-2, kernel="lanes"),
        "pairs": lambda: taigran.Simulation(specs, dt=1e-2, kernel="pairs"),
        "grains": lambda: taigran.GrainsEngine(specs, dt=1e-2),
    }
    out = {"x0": [s.positions.tolist() for s in specs], "k_table": model(1.0).k_table().tolist()}
    for name, make in makers.items():
        sim = make()
        out[name] = {"force": sim.forces().tolist()}
        sim.advance(500)
        out[name]["r"] = sim.derivatives().tolist()
        if name == "batched":
            snap = sim.snapshot(0)
            out["snapshot_types"] = np.asarray(snap.types).tolist()
            render_png("frame.png", snap.positions, snap.diameters, snap.types, snap.end, size=(160, 120))
            img = np.round(mpimg.imread("frame.png")[..., :3] * 255).astype(int)
            out["x_pixels"] = int(np.all(img == [0x2C, 0xA0, 0x2C], axis=-1).sum())  # render.py's colour for X
        del sim
        gc.collect()
    print(json.dumps(out))
    """
)


def _expected_force(x: np.ndarray, types: np.ndarray, k_x: float) -> np.ndarray:
    """The binding k_ij b_i b_j / r^2 (attractive) and the linear contact k_r (1 - r), no dashpot (k_v = 0)."""
    k = np.zeros((4, 4))
    k1, k2 = 1e-2, 1e-5
    for i, j in ((0, 0), (0, 1), (0, 2), (2, 1)):
        k[i, j] = k[j, i] = k1
    k[2, 2], k[1, 1] = k2, k1
    k[3, :] = k[:, 3] = k_x
    b = np.array([1, 1, 2, 3], float)
    f = np.zeros_like(x)
    for i in range(len(x)):
        for j in range(len(x)):
            if i == j:
                continue
            d = x[i] - x[j]
            r = np.linalg.norm(d)
            f[i] -= k[types[i], types[j]] * b[types[i]] * b[types[j]] / r**2 * d / r
            if r < 1.0:
                f[i] += 50.0 * (1.0 - r) * d / r
    return f


def _apply_recipe(root: Path) -> None:
    for name, old, new in RECIPE:
        path = root / name
        text = path.read_text()
        assert text.count(old) == 1, f"{name}: the recipe's {old.strip()!r} is not in the code once"
        path.write_text(text.replace(old, new))


def test_a_fourth_grain_type_in_two_files_runs_in_every_layout(tmp_path):
    copy = tmp_path / "pkg" / "taigran"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    _apply_recipe(copy)
    changed = sorted(
        str(p.relative_to(copy)) for p in copy.rglob("*.py") if not filecmp.cmp(p, PACKAGE / p.relative_to(copy))
    )
    assert changed == ["model.py", "render.py"]

    script = tmp_path / "fourth_type.py"
    script.write_text(CHILD)
    env = {**os.environ, "PYTHONPATH": str(copy.parent), "TAIGRAN_CACHE_DIR": str(tmp_path / "ticache")}
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=600,
                       cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])

    assert out["k_table"][3] == [1.0] * 4 and [row[3] for row in out["k_table"]] == [1.0] * 4
    types = np.array([3, 3, 0, 2, 3])
    for name in ("batched", "registers", "lanes", "pairs", "grains"):
        for b, (x, got) in enumerate(zip(out["x0"], out[name]["force"], strict=True)):
            want = _expected_force(np.array(x), types, 2e-3 * (1 + b))
            assert np.abs(np.array(got) - want).max() < 1e-15, (name, b)
        assert out[name]["r"] == out["batched"]["r"], name  # the layouts step the same bits
    moved = np.abs(np.array(out["batched"]["r"][0]) - np.array(out["x0"])).max()
    assert moved > 1e-4
    assert out["snapshot_types"] == types.tolist() and out["x_pixels"] > 50
