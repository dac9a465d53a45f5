"""A new pair-force term, plugged in the documented way (``physics.pair.EXTRA_TERMS`` and
``Model.pair_params``), runs in every loop layout and in FIRE.

The term is a test-only soft repulsion (tests/soft_term.py), U = k (R - r)^3 / 3 within R = 1.5 D. It runs in a
child process with its own kernel cache, so no kernel compiled here with the term leaks into
the other tests (or they into it).
"""

import json
import os
import subprocess
import sys
import textwrap

from soft_term import child_env

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import taigran
    import soft_term
    from soft_term import RANGE, SOFT as K, SoftModel

    soft_term.install()

    taigran.backend.init(arch="cpu", precision="f64")
    model = SoftModel(k1=0.0, k2=0.0, k_v=0.0, cutoff=2.5)
    x = np.array([[0.0, 0.0], [1.25, 0.0], [2.45, 0.1], [0.6, 1.3]])
    spec = taigran.SystemSpec(x, np.zeros(4, np.int32), model)

    def expected(x):
        f = np.zeros_like(x)
        for i in range(len(x)):
            for j in range(len(x)):
                d = x[i] - x[j]
                r = np.linalg.norm(d)
                if i != j and r < RANGE:
                    f[i] += K * (RANGE - r) ** 2 / r * d
        return f

    engines = {
        "batched": taigran.Simulation([spec], dt=1e-2, registers=False),
        "registers": taigran.Simulation([spec], dt=1e-2, registers=True),
        "grains": taigran.LargeSimulation([spec], dt=1e-2),
    }
    from taigran.engine import pairs as pairs_kernel

    for way in ("chunked", "listed"):  # the pairs kernel's two ways with its contacts
        pairs_kernel.fills_chunks = lambda x, d, way=way: way == "chunked"
        engines[f"pairs-{way}"] = taigran.Simulation([spec], dt=1e-2, kernel="pairs")
        assert engines[f"pairs-{way}"].kernel_statics == (way == "chunked",)
    out = {"expected": expected(x).tolist()}
    for name, sim in engines.items():
        f0 = sim.forces()[0]
        e0 = sim.diagnostics().energy[0]
        sim.advance(2000)
        d = sim.diagnostics()
        out[name] = {"force": f0.tolist(), "x": sim.positions()[0].tolist(), "energy_drift": float(d.energy[0] - e0),
                     "energy": float(e0), "status": d.status[0]}
    fire = taigran.Fire(taigran.Simulation([spec], dt=1e-2), dt_start=1e-2, dt_max=0.05, force_tol=1e-10)
    fire.run(max_iter=100000, force_tol=1e-10)
    out["fire"] = {"converged": bool(fire.converged[0]), "residual": float(fire.sim.diagnostics().residual[0])}
    print(json.dumps(out))
    """
)


def test_extra_pair_term_runs_in_every_layout(tmp_path):
    env = child_env({**os.environ, "TAIGRAN_CACHE_DIR": str(tmp_path / "ticache")})
    script = tmp_path / "extension_child.py"  # not soft_term.py: the child imports that one
    script.write_text(SCRIPT)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    want = out["expected"]
    for name in ("batched", "registers", "grains", "pairs-chunked", "pairs-listed"):
        r = out[name]
        got = r["force"]
        assert max(abs(a - b) for fa, fb in zip(got, want, strict=True) for a, b in zip(fa, fb, strict=True)) < 1e-14
        assert r["status"] == "running"
        # the engine reports the term's energy, and the dynamics conserve it (Gear-5, 2000 steps)
        assert abs(r["energy_drift"]) < 1e-7 * abs(r["energy"])
        assert abs(r["energy"]) > 1e-3  # the term is really there
    # every layout steps the same bits
    assert out["batched"]["x"] == out["registers"]["x"] == out["grains"]["x"]
    assert out["pairs-chunked"]["x"] == out["pairs-listed"]["x"] == out["batched"]["x"]
    assert out["fire"]["converged"] and out["fire"]["residual"] < 1e-10
