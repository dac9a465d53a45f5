"""A new pair-force term, plugged in the documented way (``physics.pair.EXTRA_TERMS`` and
``Model.pair_params``), and a new normal contact law (``physics.contact.normal.NORMAL_LAWS``, named by the model),
run in every loop layout and kernel (fields, registers, lanes, pairs, the large-N grains) and in FIRE.

The term is a test-only soft repulsion (tests/soft_term.py), U = k (R - r)^3 / 3 within R = 1.5 D. It runs in a
child process with its own kernel cache, so no kernel compiled here with the term leaks into
the other tests (or they into it). The child builds the engines one at a time on one batch (9 systems, each its
own k: every lane of the lanes kernel calls the term's own branching code with its own parameters), so the
small-system engines share one State and the kernels compiled for it.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
from soft_term import child_env

SCRIPT = textwrap.dedent(
    """
    import gc, json, sys
    import numpy as np
    import taigran
    import soft_term
    from soft_term import CUBIC, RANGE, SOFT, SoftModel
    from taigran.engine import SettleCriteria

    soft_term.install()

    taigran.backend.init(arch="cpu", precision="f64")
    rng = np.random.default_rng(5)
    # grains 0 and 1 overlap by ~0.05: the contact runs the test's normal law, F = k_r xi^3
    x0 = np.array([[0.0, 0.0], [0.95, 0.0], [2.45, 0.1], [0.6, 1.3]])
    soft = [SOFT * (1.0 + 0.25 * b) for b in range(9)]
    K_R = 50.0
    specs = [taigran.SystemSpec(x0 + rng.normal(0, 0.02, x0.shape), np.zeros(4, np.int32),
                                SoftModel(k1=0.0, k2=0.0, k_v=0.0, k_r=K_R, cutoff=2.5, soft=k, normal=CUBIC))
             for k in soft]

    def expected(x, k):
        f, touching = np.zeros_like(x), 0
        for i in range(len(x)):
            for j in range(len(x)):
                d = x[i] - x[j]
                r = np.linalg.norm(d)
                if i != j and r < RANGE:
                    f[i] += k * (RANGE - r) ** 2 / r * d
                if i != j and r < 1.0:
                    f[i] += K_R * (1.0 - r) ** 3 * d / r
                    touching += 1
        assert touching, "no pair in contact: the normal law would go untested"
        return f

    makers = {
        "batched": lambda: taigran.Simulation(specs, dt=1e-2, registers=False),
        "registers": lambda: taigran.Simulation(specs, dt=1e-2, kernel="registers"),
        "lanes": lambda: taigran.Simulation(specs, dt=1e-2, kernel="lanes"),
        "grains": lambda: taigran.GrainsEngine(specs, dt=1e-2),
        "pairs": lambda: taigran.Simulation(specs, dt=1e-2, kernel="pairs"),
    }
    # the energy checks run too (every 100 steps; no rise stops a system): the term's energy in every kernel
    crit = SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=100, energy_rise=float("inf"))
    out = {"expected": [expected(s.positions, k).tolist() for s, k in zip(specs, soft)],
           "x0": [s.positions.tolist() for s in specs]}
    for name, make in makers.items():
        sim = make()
        f0 = sim.forces()
        e0 = sim.diagnostics().energy
        sim.advance(2000, crit)
        d = sim.diagnostics()
        out[name] = {"force": f0.tolist(), "r": sim.derivatives().tolist(), "energy_drift": (d.energy - e0).tolist(),
                     "energy": e0.tolist(), "status": list(d.status), "steps": sim.steps.tolist()}
        if name in ("registers", "lanes"):
            out[name]["sys"] = sim.st.get_sys().tolist()
            out[name]["e_min"] = sim.st.get_energy()[:, 2].tolist()
        del sim
        gc.collect()  # the State goes back to the pool for the next engine
    fire = taigran.Fire(taigran.Simulation(specs, dt=1e-2), dt_start=1e-2, dt_max=0.05, force_tol=1e-10)
    fire.run(max_iter=100000, force_tol=1e-10)
    out["fire"] = {"converged": fire.converged.tolist(), "residual": fire.sim.diagnostics().residual.tolist()}
    print(json.dumps(out))
    """
)
LAYOUTS = ("batched", "registers", "lanes", "grains", "pairs")


def test_extra_pair_term_and_normal_law_run_in_every_layout(tmp_path):
    env = child_env({**os.environ, "TAIGRAN_CACHE_DIR": str(tmp_path / "ticache")})
    script = tmp_path / "extension_child.py"  # not soft_term.py: the child imports that one
    script.write_text(SCRIPT)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    want = out["expected"]
    for name in LAYOUTS:
        r = out[name]
        got = r["force"]
        for fb, wb in zip(got, want, strict=True):  # each system with its own k
            assert max(abs(a - b) for fa, fw in zip(fb, wb, strict=True) for a, b in zip(fa, fw, strict=True)) < 1e-14
        assert r["status"] == ["running"] * 9 and r["steps"] == [2000] * 9
        for drift, energy in zip(r["energy_drift"], r["energy"], strict=True):
            # the engine reports the term's and the law's energies, and the dynamics conserve them (Gear-5, 2000
            # steps; the contact opens on the way, where F''' jumps and Gear-5 loses an order: 1e-6, not 1e-7;
            # the paper's linear energy in place of the law's would be off by ~0.06)
            assert abs(drift) < 1e-6 * abs(energy)
            assert abs(energy) > 1e-3  # the term is really there
    # every layout and kernel steps the same bits, and the lanes keep the register loop's counters and energy checks
    for name in LAYOUTS[1:]:
        assert out[name]["r"] == out["batched"]["r"], name
    assert out["lanes"]["sys"] == out["registers"]["sys"] and out["lanes"]["e_min"] == out["registers"]["e_min"]
    moved = np.abs(np.array(out["batched"]["r"][0]) - np.array(out["x0"])).max()
    assert moved > 1e-3  # the soft term pushes the grains apart
    assert all(out["fire"]["converged"]) and max(out["fire"]["residual"]) < 1e-10
