"""LAMMPS as a peer: the same model, the same grains, the same time step, run by Debian's ``lmp``.

The mapping of taigran's model onto LAMMPS (version 29 Sep 2021 in Debian 12):

* 2-D discs: ``dimension 2``, ``atom_style sphere``, ``fix nve/sphere disc`` (velocity Verlet) and
  ``fix enforce2d``; every mass set to the model's mass (``set group all mass``).
* Contact: ``pair_style granular`` with ``hooke k_r k_v``, ``damping velocity`` and
  ``tangential linear_nohistory 0 0``. In that LAMMPS the normal force is
  ``F = k_n delta - eta_n v_n`` with ``eta_n = damp`` for ``damping velocity`` (``meff * damp`` for
  ``mass_velocity``, ``a * meff * damp`` for the default ``viscoelastic``), so ``damp = k_v`` exactly:
  taigran's dashpot is ``k_v`` times the normal relative velocity. The two-grain collision below
  checks it (the same restitution as taigran's Verlet to round-off, and the analytic e = 0.854468 to
  the scheme's first-order error).
* Hertz contacts (``normal = "hertz"``, docs/contacts.md): ``hertz/material E damp nu`` with taigran's
  ``youngs_modulus`` and ``poisson_ratio`` (LAMMPS: F = (4/3) E* a delta, a = sqrt(R* delta),
  E* = E / (2 (1 - nu^2)) for one material, R* = r_i r_j / (r_i + r_j) = D / 4: taigran's k xi^(3/2) with
  k = (4/3) E* sqrt(R*)); with ``k_r`` as k itself, ``hertz k_r / sqrt(R*) damp``. The viscoelastic
  dashpot (taigran: k_v sqrt(xi) dxi/dt) is ``damping viscoelastic`` (eta_n = damp a m_eff), so
  ``damp = k_v / (m_eff sqrt(R*))``; the constant dashpot with Hertz is ``damping velocity``, damp = k_v.
  ``check_hertz_collision`` compares e and the contact time at three impact speeds.
* Binding ``k_ij b_i b_j / r^2`` (attractive, all pairs): ``pair_style table linear N`` overlaid on
  the contact (``hybrid/overlay``), one table per LAMMPS type pair (types A, E, I are LAMMPS types
  1, 2, 3) with E = -k/r and F = -k/r^2, cut off beyond every pair of the assembly. Pairs whose k is
  0 get no table (they cost nothing, as in taigran).
* Held end columns: ``fix setforce 0.0 NULL NULL`` per end column (x held, y free, as taigran's
  HOLD_X) and zero initial x-velocity; the fix's global vector is the force the other grains exert
  on the column before it is zeroed, i.e. taigran's F_left / F_right (``thermo_modify norm no``: with
  ``units lj`` LAMMPS would otherwise divide extensive thermo output by the number of atoms).
* Neighbour list: a skin of 1 D with ``check yes``; the grains never move that far, so the list is
  built once (the log's "Neighbor list builds" is reported).

Run as a script for the physics checks and a timing::

    python benchmarks/lammps_peer.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import CONFIG, STRAIN, strip_spec  # noqa: E402, F401  (the strip: ends held in x, affine start)

OUT = HERE / "out" / "lammps"
LMP_NAMES = ("lmp", "lmp_serial", "lmp_stable", "lmp_mpi")


def find_lmp() -> str | None:
    """The LAMMPS binary on the PATH, or None."""
    for name in LMP_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def lammps_version(lmp: str) -> str:
    out = subprocess.run([lmp, "-h"], capture_output=True, text=True, timeout=60).stdout
    m = re.search(r"Large-scale Atomic/Molecular Massively Parallel Simulator - (.+)", out)
    return m.group(1).strip() if m else "unknown"


# ------------------------------------------------------------------ systems
def collision_spec(gap: float, speed: float = 1.0, model=None):
    """Two grains meeting head-on with relative speed ``speed`` from a surface gap ``gap``."""
    from taigran.engine import SystemSpec
    from taigran.model import A, Model

    model = model or Model(k1=0.0, k2=0.0)
    D = model.diameter
    x = np.array([[-(D + gap) / 2, 0.0], [(D + gap) / 2, 0.0]])
    v = np.array([[speed / 2, 0.0], [-speed / 2, 0.0]])
    return SystemSpec(x, np.array([A, A]), model, velocities=v)


# ------------------------------------------------------------------ inputs
@dataclass
class LammpsRun:
    steps: int
    loop_time: float
    positions: np.ndarray
    velocities: np.ndarray
    thermo: dict
    neighbor_builds: int
    breakdown: dict = field(default_factory=dict)  # section -> seconds (Pair, Neigh, Comm, Modify, ...)
    cpu_percent: float = float("nan")  # the log's "% CPU use" over the loop
    log: str = ""
    omega: np.ndarray = field(default_factory=lambda: np.zeros(0))  # each grain's angular velocity (z)

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.loop_time if self.loop_time > 0 else float("nan")


def _table_section(f, name: str, k: float, r_lo: float, r_hi: float, n: int) -> None:
    f.write(f"{name}\nN {n} R {r_lo:.17g} {r_hi:.17g}\n\n")
    for i, r in enumerate(np.linspace(r_lo, r_hi, n)):
        f.write(f"{i + 1} {r:.17g} {-k / r:.17g} {-k / r**2:.17g}\n")
    f.write("\n")


def granular_coeffs(m) -> str:
    """LAMMPS ``pair_coeff`` words of ``pair_style granular`` for taigran's contact law (the module's mapping)."""
    r_eff, m_eff = m.diameter / 4.0, m.mass / 2.0
    damping = {"constant": ("velocity", m.k_v), "viscoelastic": ("viscoelastic", m.k_v / (m_eff * math.sqrt(r_eff)))}
    style, damp = damping[m.damping]
    if m.normal == "linear":
        normal = f"hooke {m.k_r:.17g} {damp:.17g}"
    elif m.youngs_modulus is not None:
        normal = f"hertz/material {m.youngs_modulus:.17g} {damp:.17g} {m.poisson_ratio:.17g}"
    else:
        normal = f"hertz {m.normal_stiffness / math.sqrt(r_eff):.17g} {damp:.17g}"
    if m.tangential == "linear_history":
        # LAMMPS's tangential dashpot is x_gamma times the normal one's coefficient (damping velocity: k_v)
        if m.gamma_t and not (m.damping == "constant" and m.k_v > 0):
            raise ValueError("gamma_t > 0 needs the constant dashpot, k_v > 0: LAMMPS's x_gamma,t = gamma_t / k_v")
        x_gamma = (m.gamma_t or 0.0) / m.k_v if m.gamma_t else 0.0
        tangential = f"linear_history {m.k_t:.17g} {x_gamma:.17g} {m.mu:.17g}"
    else:
        tangential = "linear_nohistory 0.0 0.0"
    rolling = ""
    if m.rolling == "sds":
        rolling = f" rolling sds {m.k_roll:.17g} {m.gamma_roll or 0.0:.17g} {m.mu_roll:.17g}"
    return f"{normal} tangential {tangential}{rolling} damping {style}"


def write_inputs(
    workdir: Path,
    spec,
    dt: float,
    steps: int,
    cutoff: float | None = None,
    table_file_points: int = 20000,
    table_points: int = 100000,
    dump: bool = True,
) -> Path:
    """Write data, table and input files for one taigran SystemSpec; return the input file."""
    from taigran.engine import CLAMP, HOLD_X, LEFT_END, RIGHT_END

    workdir.mkdir(parents=True, exist_ok=True)
    m = spec.model
    x = np.asarray(spec.positions, float)
    n = len(x)
    v = np.zeros_like(x) if spec.velocities is None else np.asarray(spec.velocities, float)
    w = np.zeros(n) if spec.angular_velocities is None else np.broadcast_to(np.asarray(spec.angular_velocities), (n,))
    hold = np.zeros(n, int) if spec.hold is None else np.asarray(spec.hold)
    end = np.zeros(n, int) if spec.end is None else np.asarray(spec.end)
    v = v.copy()
    v[hold == HOLD_X, 0] = 0.0
    v[hold == CLAMP] = 0.0
    types = np.asarray(spec.types)
    span = float(np.max(np.linalg.norm(x[:, None] - x[None], axis=-1)))
    cutoff = float(cutoff or math.ceil(span + 4.0 * m.diameter))  # every pair, with room to move
    box = cutoff + span + 10.0
    cx, cy = x.mean(axis=0)
    with open(workdir / "system.data", "w") as f:
        f.write(f"taigran system, {n} grains\n\n{n} atoms\n3 atom types\n\n")
        f.write(f"{cx - box:.6f} {cx + box:.6f} xlo xhi\n{cy - box:.6f} {cy + box:.6f} ylo yhi\n")
        f.write("-0.5 0.5 zlo zhi\n\nAtoms # sphere\n\n")
        for i in range(n):
            f.write(f"{i + 1} {types[i] + 1} {m.diameter:.17g} 1.0 {x[i, 0]:.17g} {x[i, 1]:.17g} 0.0\n")
        f.write("\nVelocities\n\n")
        for i in range(n):
            f.write(f"{i + 1} {v[i, 0]:.17g} {v[i, 1]:.17g} 0.0 0.0 0.0 {w[i]:.17g}\n")
    kbb = m.k_table() * np.outer(np.asarray(m.b, float), np.asarray(m.b, float))
    pairs = [(a, b) for a in range(3) for b in range(a, 3) if kbb[a, b] != 0.0]
    present = set(types.tolist())
    pairs = [(a, b) for a, b in pairs if a in present and b in present]
    lines = [
        "# generated by benchmarks/lammps_peer.py: taigran's model in LAMMPS",
        "units lj",
        "atom_modify map array",
        "dimension 2",
        "atom_style sphere",
        "boundary f f p",
        "comm_modify vel yes",
        "read_data system.data",
        f"set group all mass {m.mass:.17g}",
    ]
    gran = granular_coeffs(m)
    if pairs:
        r_lo = 0.3 * m.diameter
        with open(workdir / "binding.table", "w") as f:
            f.write("# taigran binding: E = -k/r, F = -dE/dr = -k/r^2 (attractive)\n\n")
            for a, b in pairs:
                _table_section(f, f"K_{a + 1}_{b + 1}", kbb[a, b], r_lo, cutoff, table_file_points)
        lines.append(f"pair_style hybrid/overlay granular table linear {table_points}")
        lines.append(f"pair_coeff * * granular {gran}")
        for a, b in pairs:
            lines.append(f"pair_coeff {a + 1} {b + 1} table binding.table K_{a + 1}_{b + 1} {cutoff:.17g}")
    else:
        lines.append("pair_style granular")
        lines.append(f"pair_coeff * * {gran}")
    lines += [
        f"neighbor {m.diameter:.6g} bin",
        "neigh_modify delay 0 every 1 check yes",
        # the moment of inertia: a disc's m d^2 / 8 (taigran's default) or, with model.inertia = "sphere", m d^2 / 10
        "fix integrate all nve/sphere" + ("" if m.inertia == "sphere" else " disc"),
    ]
    thermo = ["step", "pe", "ke"]
    for name, flag in (("left", LEFT_END), ("right", RIGHT_END)):
        ids = np.flatnonzero(end == flag)
        if ids.size:
            codes = set(hold[ids].tolist())
            if len(codes) != 1 or codes.pop() not in (HOLD_X, CLAMP):
                raise ValueError(f"{name} end column: every grain held (HOLD_X or CLAMP) alike")
            lines.append(f"group {name} id " + " ".join(str(i + 1) for i in ids))
            yfix = "NULL" if hold[ids[0]] == HOLD_X else "0.0"
            lines.append(f"fix hold_{name} {name} setforce 0.0 {yfix} NULL")
            thermo.append(f"f_hold_{name}[1]")
    others = np.flatnonzero((end == 0) & (hold != 0))
    for code, yfix, name in ((HOLD_X, "NULL", "heldx"), (CLAMP, "0.0", "clamped")):
        ids = others[hold[others] == code]
        if ids.size:
            lines.append(f"group {name} id " + " ".join(str(i + 1) for i in ids))
            lines.append(f"fix hold_{name} {name} setforce 0.0 {yfix} NULL")
    lines += [
        "fix plane all enforce2d",
        f"timestep {dt:.17g}",
        "thermo_style custom " + " ".join(thermo),
        "thermo_modify norm no format float %.17g",
        f"thermo {max(1, int(steps))}",
        f"run {int(steps)}",
    ]
    if dump:
        lines.append("write_dump all custom final.dump id x y vx vy omegaz modify format float %.17g sort id")
    path = workdir / "in.lammps"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_lammps(workdir: Path, lmp: str | None = None, timeout: float = 600) -> LammpsRun:
    """Run ``in.lammps`` in ``workdir`` (serial) and parse the log."""
    lmp = lmp or find_lmp()
    if lmp is None:
        raise RuntimeError("LAMMPS (lmp) is not on the PATH: apt-get install -y lammps")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [lmp, "-in", "in.lammps", "-log", "log.lammps", "-screen", "none", "-nocite"],
        cwd=workdir,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
    log = (workdir / "log.lammps").read_text() if (workdir / "log.lammps").exists() else ""
    if proc.returncode != 0:
        tail = "\n".join((log or proc.stdout + proc.stderr).splitlines()[-15:])
        raise RuntimeError(f"LAMMPS failed (exit {proc.returncode}) in {workdir}:\n{tail}")
    return parse_log(workdir, log)


def parse_log(workdir: Path, log: str) -> LammpsRun:
    m = re.search(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps", log)
    if not m:
        raise RuntimeError(f"no 'Loop time' in {workdir}/log.lammps")
    loop_time, steps = float(m.group(1)), int(m.group(2))
    lines = log.splitlines()
    thermo: dict = {}
    for k, line in enumerate(lines):
        if line.startswith("Step ") or line.strip().startswith("Step "):
            names = line.split()
            rows = []
            for row in lines[k + 1 :]:
                if row.startswith("Loop time"):
                    break
                parts = row.split()
                if len(parts) == len(names):
                    rows.append([float(p) for p in parts])
            thermo = {n: np.array([r[j] for r in rows]) for j, n in enumerate(names)}
    builds = re.search(r"Neighbor list builds = (\d+)", log)
    cpu = re.search(r"([0-9.]+)% CPU use", log)
    breakdown = {}
    for sec in ("Pair", "Neigh", "Comm", "Output", "Modify", "Other"):
        bm = re.search(rf"^{sec}\s+\|\s*([0-9.eE+-]+)", log, re.M)
        if bm:
            breakdown[sec] = float(bm.group(1))
        elif sec == "Other":
            om = re.search(r"^Other\s+\|\s+\|\s*([0-9.eE+-]+)", log, re.M)
            if om:
                breakdown[sec] = float(om.group(1))
    dump = workdir / "final.dump"
    pos = vel = np.zeros((0, 2))
    if dump.exists():
        data = np.loadtxt(dump, skiprows=9, ndmin=2)
        data = data[np.argsort(data[:, 0])]
        pos, vel = data[:, 1:3], data[:, 3:5]
        omega = data[:, 5] if data.shape[1] > 5 else np.zeros(len(data))
    return LammpsRun(
        omega=omega if dump.exists() else np.zeros(0),
        steps=steps,
        loop_time=loop_time,
        positions=pos,
        velocities=vel,
        thermo=thermo,
        neighbor_builds=int(builds.group(1)) if builds else -1,
        cpu_percent=float(cpu.group(1)) if cpu else float("nan"),
        breakdown=breakdown,
        log=log,
    )


# ------------------------------------------------------------------ checks
def check_collision(phases: int = 8, dt: float = 1e-3, lmp: str | None = None) -> dict:
    """Two-grain collision at ``phases`` onset phases: LAMMPS against taigran's Verlet and the analytic e."""
    from taigran.engine import Simulation
    from taigran.model import Model, collision_analytic

    model = Model(k1=0.0, k2=0.0)
    exact = collision_analytic(model.k_r, model.k_v, model.mass, model.mass)
    speed, gap0 = 1.0, 0.05
    gaps = gap0 + np.arange(phases) / phases * speed * dt
    steps = int(math.ceil((gaps.max() / speed + 1.5 * exact.contact_time + 0.05) / dt))
    e_lmp, e_tai = [], []
    specs = [collision_spec(g, speed, model) for g in gaps]
    sim = Simulation(specs, dt=dt, scheme="verlet")
    sim.advance(steps)
    v = sim.velocities()
    e_tai = (v[:, 1, 0] - v[:, 0, 0]) / speed
    for k, spec in enumerate(specs):
        wd = OUT / f"collide_{k}"
        write_inputs(wd, spec, dt, steps)
        run = run_lammps(wd, lmp)
        e_lmp.append((run.velocities[1, 0] - run.velocities[0, 0]) / speed)
    e_lmp = np.array(e_lmp)
    return {
        "dt": dt,
        "phases": phases,
        "e_analytic": exact.restitution,
        "e_lammps_mean": float(e_lmp.mean()),
        "e_taigran_verlet_mean": float(e_tai.mean()),
        "max_abs_diff_lammps_taigran": float(np.abs(e_lmp - e_tai).max()),
        "e_lammps_each": e_lmp.tolist(),
    }


def check_oblique_collision(angles=(5.0, 20.0, 45.0, 80.0), phases: int = 1, lmp: str | None = None) -> dict:
    """The collide scene at each angle between the relative velocity and the line of centres at first touch
    (``protocol.angle``; no friction: LAMMPS's ``tangential linear_nohistory 0 0``), taigran's Verlet against
    LAMMPS's at the scene's dt on the same systems: each grain's lab-frame velocity after (averaged over the
    phases, so one phase by default: each system's own against LAMMPS's)."""
    import taigran
    from taigran.protocols.collide import collide, collision_specs, run_time

    rows = []
    for angle in angles:
        scene = taigran.load_scene("collide", [f"protocol.angle={angle}", f"protocol.phases={phases}",
                                               "integrator.scheme=verlet"])  # fmt: skip
        ours = collide(scene)
        dt = scene.integrator.dt
        steps = int(math.ceil(run_time(scene) / dt))
        v_l = []
        for k, spec in enumerate(collision_specs(scene)):
            wd = OUT / f"oblique_{angle:g}_{k}"
            write_inputs(wd, spec, dt, steps)
            v_l.append(run_lammps(wd, lmp).velocities[:, :2])
        v_l = np.mean(v_l, axis=0)
        rows.append({"angle": angle, "dt": dt, "e_n": ours.restitution, "e_t": ours.restitution_tangential,
                     "v_after_taigran": ours.v_after, "v_after_lammps": v_l.tolist(),
                     "max_abs_diff": float(np.abs(v_l - np.array(ours.v_after)).max())})  # fmt: skip
    return {"phases": phases, "rows": rows}


def check_frictional_collision(angles=(5.0, 20.0, 45.0, 60.0, 80.0), mus=(0.3, 0.0), k_t: float = 20.0,
                               inertia: str = "sphere", variant: str = "lammps",
                               lmp: str | None = None) -> dict:  # fmt: skip
    """The collide scene with friction (``model.tangential = "linear_history"``, k_t, no tangential dashpot, each
    mu of ``mus``) at each angle, taigran's Verlet against LAMMPS's ``tangential linear_history`` on the same
    system (one phase): each grain's lab-frame velocity and angular velocity after. ``variant`` is taigran's
    ``model.friction_variant``: "lammps" is LAMMPS's own; "conserving" differs by O(overlap / d)."""
    import taigran
    from taigran.protocols.collide import collide, collision_specs, run_time

    rows = []
    for mu in mus:
        for angle in angles:
            scene = taigran.load_scene("collide", [
                f"protocol.angle={angle}", "protocol.phases=1", "integrator.scheme=verlet",
                "model.tangential=linear_history", f"model.k_t={k_t}", f"model.mu={mu}",
                f"model.inertia={inertia}", f"model.friction_variant={variant}"])  # fmt: skip
            ours = collide(scene)
            dt = scene.integrator.dt
            (spec,) = collision_specs(scene)
            wd = OUT / f"friction_{mu:g}_{angle:g}"
            write_inputs(wd, spec, dt, int(math.ceil(run_time(scene) / dt)))
            run = run_lammps(wd, lmp)
            v, w = np.array(ours.v_after), np.array(ours.omega_after)
            rows.append({"mu": mu, "angle": angle, "dt": dt, "e_n": ours.restitution,
                         "e_t": ours.restitution_tangential, "v_after_taigran": ours.v_after,
                         "v_after_lammps": run.velocities.tolist(), "omega_after_taigran": ours.omega_after,
                         "omega_after_lammps": run.omega.tolist(),
                         "max_abs_diff_v": float(np.abs(run.velocities - v).max()),
                         "max_abs_diff_omega": float(np.abs(run.omega - w).max())})  # fmt: skip
    return {"k_t": k_t, "inertia": inertia, "variant": variant, "rows": rows}


def check_rolling_collision(angles=(10.0, 40.0, 70.0), spin: float = 3.0, k_roll: float = 10.0,
                            mu_roll: float = 0.1, inertia: str = "sphere", lmp: str | None = None) -> dict:  # fmt: skip
    """Rolling resistance (``model.rolling = "sds"``, LAMMPS's ``rolling sds k_roll 0 mu_roll``) beside the
    tangential ``linear_history`` (k_t = 20, mu = 0.3): the collide scene's pair, grain 1 spinning at ``spin`` at
    the start (a relative spin for the rolling spring to resist), taigran's Verlet with ``friction_variant =
    "lammps"`` against LAMMPS, one phase: each grain's velocity and angular velocity after."""
    import dataclasses

    import taigran
    from taigran.protocols.collide import collision_specs, run_time

    rows = []
    for angle in angles:
        scene = taigran.load_scene("collide", [
            f"protocol.angle={angle}", "protocol.phases=1", "integrator.scheme=verlet",
            "model.tangential=linear_history", "model.k_t=20", "model.mu=0.3", f"model.inertia={inertia}",
            "model.friction_variant=lammps", "model.rolling=sds", f"model.k_roll={k_roll}",
            f"model.mu_roll={mu_roll}"])  # fmt: skip
        (spec,) = collision_specs(scene)
        spec = dataclasses.replace(spec, angular_velocities=np.array([0.0, spin]))
        dt = scene.integrator.dt
        steps = int(math.ceil(run_time(scene) / dt))
        sim = taigran.Simulation([spec], dt=dt, scheme="verlet")
        sim.advance(steps)
        v, w = sim.velocities()[0], sim.angular_velocities()[0]
        wd = OUT / f"rolling_{angle:g}"
        write_inputs(wd, spec, dt, steps)
        run = run_lammps(wd, lmp)
        rows.append({"angle": angle, "omega_after_taigran": w.tolist(), "omega_after_lammps": run.omega.tolist(),
                     "v_after_taigran": v.tolist(), "v_after_lammps": run.velocities.tolist(),
                     "max_abs_diff_v": float(np.abs(run.velocities - v).max()),
                     "max_abs_diff_omega": float(np.abs(run.omega - w).max())})  # fmt: skip
        del sim
    return {"spin": spin, "k_roll": k_roll, "mu_roll": mu_roll, "rows": rows}


def check_hertz_collision(speeds=(0.1, 1.0, 3.0), dampings=(0.0, 1.0), phases: int = 8, lmp: str | None = None,
                          lmp_dt: float = 1e-5) -> dict:  # fmt: skip
    """The ``collide_hertz`` scene at each impact speed, undamped and with the viscoelastic dashpot (k_v in
    ``dampings``): e and the contact time of taigran's Gear-5 at the scene's dt and of its Verlet at ``lmp_dt``
    against LAMMPS's ``hertz/material`` at ``lmp_dt`` (velocity Verlet), on the same contact-onset phases.
    LAMMPS's are measured as taigran's are: from the free flight after the contact (e = v_out / v,
    t_c = T - gap / v - separation / v_out)."""
    import taigran
    from taigran.protocols.collide import collide, onset_gaps, run_time

    rows = []
    for k_v in dampings:
        for speed in speeds:
            over = [f"protocol.speed={speed}", f"protocol.phases={phases}", f"model.k_v={k_v}"]
            if k_v:
                over.append("model.damping=viscoelastic")
            scene = taigran.load_scene("collide_hertz", over)
            gear = collide(scene)
            fine = taigran.load_scene("collide_hertz", [*over, "integrator.scheme=verlet", f"integrator.dt={lmp_dt}"])
            verlet = collide(fine)
            gaps, steps = onset_gaps(fine), int(math.ceil(run_time(fine) / lmp_dt))
            e_l, t_l = [], []
            for k, g in enumerate(gaps):
                wd = OUT / f"hertz_{k_v:g}_{speed:g}_{k}"
                write_inputs(wd, collision_spec(g, speed, fine.model), lmp_dt, steps)
                run = run_lammps(wd, lmp)
                v_out = run.velocities[1, 0] - run.velocities[0, 0]
                sep = run.positions[1, 0] - run.positions[0, 0] - fine.model.diameter
                e_l.append(v_out / speed)
                t_l.append(steps * lmp_dt - g / speed - sep / v_out)
            e_l, t_l = np.array(e_l), np.array(t_l)
            rows.append({
                "k_v": k_v, "speed": speed, "e_lammps": float(e_l.mean()), "t_c_lammps": float(t_l.mean()),
                "e_gear5": gear.restitution, "t_c_gear5": gear.contact_time, "gear5_dt": scene.integrator.dt,
                "e_verlet": verlet.restitution, "t_c_verlet": verlet.contact_time,
                "e_analytic": gear.restitution_analytic, "t_c_analytic": gear.contact_time_analytic,
                "gear5_vs_lammps_e": abs(gear.restitution - e_l.mean()),
                "gear5_vs_lammps_t_c": abs(gear.contact_time / t_l.mean() - 1),
                "verlet_vs_lammps_e_each": float(np.abs(np.array(verlet.restitution_each) - e_l).max()),
                "verlet_vs_lammps_t_c_each": float(np.abs(np.array(verlet.contact_time_each) / t_l - 1).max()),
                "lammps_coeffs": granular_coeffs(fine.model),
            })  # fmt: skip
    return {"lmp_dt": lmp_dt, "phases": phases, "rows": rows}


def check_strip(steps: int = 20000, dt: float = 1e-3, lmp: str | None = None) -> dict:
    """The strip from the same strained start: LAMMPS against taigran's Verlet after ``steps`` steps."""
    from taigran.engine import Simulation

    spec = strip_spec()
    wd = OUT / "strip_check"
    write_inputs(wd, spec, dt, steps)
    run = run_lammps(wd, lmp)
    sim = Simulation([spec], dt=dt, scheme="verlet")
    d0 = sim.diagnostics()
    sim.advance(steps)
    d = sim.diagnostics()
    x, v = sim.positions()[0], sim.velocities()[0]
    th = run.thermo
    return {
        "steps": steps,
        "dt": dt,
        "max_position_diff": float(np.abs(run.positions - x).max()),
        "max_velocity_diff": float(np.abs(run.velocities - v).max()),
        "F_left_start": [float(th["f_hold_left[1]"][0]), float(d0.f_left[0])],
        "F_left_end": [float(th["f_hold_left[1]"][-1]), float(d.f_left[0])],
        "F_right_end": [float(th["f_hold_right[1]"][-1]), float(d.f_right[0])],
        "energy_end": [float(th["PotEng"][-1] + th["KinEng"][-1]), float(d.energy[0])],
        "neighbor_builds": run.neighbor_builds,
    }


def check_settled(t_final: float = 2500.0, dt: float = 1e-3, lmp: str | None = None) -> dict:
    """LAMMPS run to ``t_final`` from the strained start: its end-column F against taigran's FIRE minimum."""
    from taigran.engine import Fire, Simulation
    from taigran.model import contact_time

    spec = strip_spec()
    steps = int(round(t_final / dt))
    wd = OUT / "strip_settle"
    write_inputs(wd, spec, dt, steps)
    run = run_lammps(wd, lmp, timeout=1800)
    sim = Simulation([spec], dt=dt)
    fire = Fire(sim, dt_start=10 * dt, dt_max=contact_time(spec.model) / 10)
    fire.run(max_iter=10**6, force_tol=1e-12)
    d = sim.diagnostics()
    th = run.thermo
    fl, fr = float(th["f_hold_left[1]"][-1]), float(th["f_hold_right[1]"][-1])
    F_lmp, F_ref = (fl - fr) / 2, float((d.f_left[0] - d.f_right[0]) / 2)
    return {
        "t_final": t_final,
        "F_lammps": F_lmp,
        "F_fire": F_ref,
        "relative_diff": abs(F_lmp - F_ref) / abs(F_ref),
        "F_left_lammps": fl,
        "F_right_lammps": fr,
        "kinetic_lammps": float(th["KinEng"][-1]),
        "fire_residual": float(d.residual[0]),
        "loop_time": run.loop_time,
    }


# ------------------------------------------------------------------ timing
def time_strip(steps: int = 200000, repeats: int = 3, dt: float = 1e-3, lmp: str | None = None, spec=None) -> dict:
    """Best of ``repeats`` LAMMPS runs of the 15-grain strip: steps/s from the log's Loop time."""
    spec = spec or strip_spec()
    wd = OUT / "strip_timing"
    write_inputs(wd, spec, dt, steps, dump=False)
    runs = [run_lammps(wd, lmp) for _ in range(repeats)]
    best = max(runs, key=lambda r: r.steps_per_s)
    return {
        "steps": steps,
        "loop_time": best.loop_time,
        "steps_per_s": best.steps_per_s,
        "cpu_percent": best.cpu_percent,
        "steps_per_cpu_s": max(r.steps_per_s / (r.cpu_percent / 100) for r in runs),
        "all_steps_per_s": [r.steps_per_s for r in runs],
        "breakdown": best.breakdown,
        "neighbor_builds": best.neighbor_builds,
    }


def time_strip_parallel(copies: int = 2, steps: int = 200000, dt: float = 1e-3, lmp: str | None = None) -> dict:
    """``copies`` independent LAMMPS processes at once (one strip each): their summed steps/s."""
    lmp = lmp or find_lmp()
    spec = strip_spec()
    dirs = []
    for k in range(copies):
        wd = OUT / f"strip_parallel_{k}"
        write_inputs(wd, spec, dt, steps, dump=False)
        dirs.append(wd)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(
            [lmp, "-in", "in.lammps", "-log", "log.lammps", "-screen", "none", "-nocite"],
            cwd=wd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        for wd in dirs
    ]
    for p in procs:
        p.wait()
    wall = time.perf_counter() - t0
    runs = [parse_log(wd, (wd / "log.lammps").read_text()) for wd in dirs]
    return {
        "copies": copies,
        "steps_per_s_each": [r.steps_per_s for r in runs],
        "sum_steps_per_s": float(sum(r.steps_per_s for r in runs)),
        "wall_s": wall,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small checks and a short timing")
    args = ap.parse_args(argv)
    lmp = find_lmp()
    if lmp is None:
        print("lammps_peer: no LAMMPS binary (lmp) on the PATH; skipped (apt-get install -y lammps)")
        return 0
    import taigran

    taigran.backend.ensure()
    print(f"LAMMPS {lammps_version(lmp)} at {lmp}")
    c = check_collision(phases=2 if args.quick else 8)
    print(
        f"collision: e LAMMPS {c['e_lammps_mean']:.10f}, taigran verlet {c['e_taigran_verlet_mean']:.10f}, "
        f"analytic {c['e_analytic']:.10f}; max |LAMMPS - taigran| per phase "
        f"{c['max_abs_diff_lammps_taigran']:.2e}"
    )
    o = check_oblique_collision(angles=(5.0, 45.0, 80.0) if args.quick else (5.0, 20.0, 45.0, 60.0, 80.0))
    for r in o["rows"]:
        print(f"  at {r['angle']:g} degrees: e_n {r['e_n']:.8f}, e_t {r['e_t']:.8f}; v_after taigran verlet "
              f"{r['v_after_taigran'][1]}, LAMMPS {r['v_after_lammps'][1]} (grain 1)")  # fmt: skip
    print(f"oblique collision (no friction, {o['phases']} phases, dt = {o['rows'][0]['dt']:g}): "
          f"max |v_after LAMMPS - taigran| {max(r['max_abs_diff'] for r in o['rows']):.2e}")  # fmt: skip
    worst = {}
    for variant in ("lammps", "conserving"):
        fr = check_frictional_collision(angles=(5.0, 45.0, 80.0) if args.quick else (5.0, 20.0, 45.0, 60.0, 80.0),
                                        mus=(0.3,) if args.quick else (0.3, 0.0), variant=variant)  # fmt: skip
        worst[variant] = [max(r[k] for r in fr["rows"]) for k in ("max_abs_diff_v", "max_abs_diff_omega")]
    print(f"frictional collision (linear_history k_t = {fr['k_t']:g}, inertia {fr['inertia']}, Verlet, one phase): "
          f"friction_variant lammps: max |v_after LAMMPS - taigran| {worst['lammps'][0]:.2e}, |omega_after| "
          f"{worst['lammps'][1]:.2e}; conserving (its spin lever at the contact point): {worst['conserving'][0]:.2e}, "
          f"{worst['conserving'][1]:.2e}")  # fmt: skip
    ro = check_rolling_collision()
    print(f"rolling resistance (rolling sds k_roll = {ro['k_roll']:g}, mu_roll = {ro['mu_roll']:g}, grain 1 spinning "
          f"at {ro['spin']:g}): max |v_after LAMMPS - taigran| {max(r['max_abs_diff_v'] for r in ro['rows']):.2e}, "
          f"|omega_after| {max(r['max_abs_diff_omega'] for r in ro['rows']):.2e}")  # fmt: skip
    h = check_hertz_collision(phases=2 if args.quick else 8, lmp_dt=1e-4 if args.quick else 1e-5)
    print(f"hertz collision (collide_hertz; LAMMPS and taigran Verlet at dt = {h['lmp_dt']:g}, taigran Gear-5 at "
          f"dt = {h['rows'][0]['gear5_dt']:g}, {h['phases']} phases):")  # fmt: skip
    for r in h["rows"]:
        print(
            f"  k_v {r['k_v']:g} speed {r['speed']:g}: e LAMMPS {r['e_lammps']:.8f} gear5 {r['e_gear5']:.8f} "
            f"(diff {r['gear5_vs_lammps_e']:.1e}); t_c LAMMPS {r['t_c_lammps']:.8f} gear5 {r['t_c_gear5']:.8f} "
            f"(rel diff {r['gear5_vs_lammps_t_c']:.1e}); verlet vs LAMMPS per phase: "
            f"e {r['verlet_vs_lammps_e_each']:.1e}, t_c {r['verlet_vs_lammps_t_c_each']:.1e}"
        )
    worst = max(max(r["gear5_vs_lammps_e"], r["gear5_vs_lammps_t_c"]) for r in h["rows"])
    same = max(max(r["verlet_vs_lammps_e_each"], r["verlet_vs_lammps_t_c_each"]) for r in h["rows"])
    print(f"hertz collision: worst gear5 - LAMMPS {worst:.2e}; worst verlet - LAMMPS per phase {same:.2e}")
    s = check_strip(steps=2000 if args.quick else 20000)
    print(
        f"strip after {s['steps']} steps: max |dx| {s['max_position_diff']:.2e}, max |dv| "
        f"{s['max_velocity_diff']:.2e}, F_left LAMMPS/taigran {s['F_left_end'][0]:.12g} / "
        f"{s['F_left_end'][1]:.12g}"
    )
    t = time_strip(steps=20000 if args.quick else 200000, repeats=1 if args.quick else 3)
    print(f"LAMMPS 15-grain strip: {t['steps_per_s']:.4g} steps/s (Loop time {t['loop_time']:.4g} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
