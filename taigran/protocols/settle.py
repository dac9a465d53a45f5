"""What the strain experiments share: strip systems at a list of strains, a settle mode, the end forces.

``strain_systems`` builds one system per configuration x strain; ``settle_and_measure``
settles a batch in one mode (MD to the tolerances, FIRE, or the paper's fixed time),
through the driver (``taigran.run.drive``) in every mode, and measures F on the end
columns; ``fit_variants`` fits Y1 per configuration. The strain and reproduce protocols
are built from these.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .. import analysis, interrupts
from ..config import Scene
from ..engine import (
    CLAMP,
    HOLD_X,
    LEFT_END,
    NOT_END,
    RIGHT_END,
    Fire,
    SettleCriteria,
    Simulation,
    SystemSpec,
)
from ..engine import make_engine as engine_for
from ..errors import InputError, SimulationDiverged
from ..lattice import Lattice, concentration, format_config, parse_config
from ..model import A, I, Model, contact_time
from ..observers import Attached
from ..observers.sampling import EndForceSampler
from ..physics import timestep
from ..run import announce, drive

if TYPE_CHECKING:
    from .strain import StrainProtocol


def strained_positions(lattice: Lattice, strain: float, start: str) -> np.ndarray:
    """Lattice positions with the end columns L0 (1 + s) apart (MODEL.md open choice 3)."""
    x = lattice.positions.copy()
    x_left = x[lattice.left, 0][0]
    if start == "affine":
        x[:, 0] = x_left + (x[:, 0] - x_left) * (1.0 + strain)
    else:  # move_end: only the right end column moves
        x[lattice.right, 0] += strain * lattice.L0
    return x


@dataclass(frozen=True)
class Variant:
    """One configuration (and model) of a strain batch; every strain is applied to it."""

    config: str
    model: Model
    label: dict = field(default_factory=dict)


def variant_count(assembly) -> int:
    """How many configurations ``default_variants`` makes, counted without making them (each is a
    bitstring as long as the lattice: 40 MB for a 40,000 x 1,000 lattice)."""
    if assembly.concentration is not None or not (assembly.configs or assembly.config):
        return 1
    return len(assembly.configs or [assembly.config])


def settle_stages(scene: Scene, kind: str, systems: int, grains: int, modes: list[str], variants: int) -> list:
    """The estimate's stages (``taigran.estimate.Stage``) of a batch of ``systems`` strips settled in each
    of ``modes`` (md, fire, paper) in turn, after the rest stage where the strain origin is the rest length."""
    from ..estimate import Stage, fire_iterations, rest_stage

    proto, cutoff = scene.protocol, scene.model.cutoff
    stages = rest_stage(scene, variants, getattr(proto, "strain_origin", "lattice") == "rest")
    for mode in modes:
        dt = proto.paper_dt if mode == "paper" else scene.integrator.dt
        if getattr(proto, "steps", 0) > 0:
            stages.append(Stage(f"{kind} (fixed steps)", systems, grains, proto.steps, cutoff))
        elif mode == "paper":
            stages.append(Stage(f"{kind} (paper)", systems, grains, math.ceil(proto.t_paper / dt), cutoff))
        elif mode == "md":
            stages.append(Stage(f"{kind} (MD settle)", systems, grains, math.ceil(proto.t_final / dt), cutoff, True))
        else:
            cap = math.ceil(proto.t_final / dt)
            typical = min(cap, fire_iterations(scene))
            stages.append(Stage(f"{kind} (FIRE)", systems, grains, cap, cutoff, True, typical))
    return stages


def one_config_points(base: dict, configs: list[str]) -> list[tuple[dict, dict]]:
    """A sweep's points of a scene (``base``, a ``Scene.to_dict()``) that names its configurations in the
    assembly: one per configuration, always in assembly.config, so that equal scenes hash equal."""
    out = []
    for config in configs:
        d = copy.deepcopy(base)
        d["assembly"].update(config=config, configs=[])
        out.append((d, {"config": config}))
    return out


def default_variants(scene: Scene) -> list[Variant]:
    asm = scene.assembly
    if asm.concentration is not None:
        return [Variant(random_config(scene), scene.model)]
    if not asm.configs and not asm.config:
        lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
        return [Variant(format_config(np.full(lattice.n, A), lattice), scene.model)]
    return [Variant(c, scene.model) for c in (asm.configs or [asm.config])]


def random_config(scene: Scene) -> str:
    """Interstitials at round(C x interior) interior grains chosen by the seeded generator."""
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    types = np.full(lattice.n, A, dtype=np.int32)
    rng = np.random.default_rng(asm.seed)
    n_i = int(round(asm.concentration * lattice.interior.size))
    types[rng.choice(lattice.interior, n_i, replace=False)] = I
    return format_config(types, lattice)


def make_engine(scene: Scene, specs: list[SystemSpec], dt: float | None = None, energy_guard: float | None = 0.05):
    """The engine layout the scene's size and cutoff call for (:func:`taigran.engine.make_engine`)."""
    i = scene.integrator
    dt = i.dt if dt is None else dt
    return engine_for(specs, dt, scheme=i.scheme, dt_check=i.dt_check, events=i.events, cutoff=scene.model.cutoff,
                      energy_guard=energy_guard)  # fmt: skip


def fire_for(sim, dt: float, force_tol: float, per_contact: float = 10.0) -> Fire:
    """FIRE over ``sim`` as the protocols settle with it: its start step the smaller of 10 dt and a tenth of the
    fastest contact's duration (the lightest grains', where the grains' masses differ), its largest step
    1 / ``per_contact`` of that duration."""
    t_c = min(contact_time(s.model) * math.sqrt(s.grain_masses().min() / s.model.mass) for s in sim.systems)
    return Fire(sim, dt_start=min(dt * 10, t_c / 10), dt_max=t_c / per_contact, force_tol=force_tol)


def omega_dt_of(scene: Scene, dt: float) -> float:
    return timestep.advise(*timestep.case(dt, scene.model)[:3], scene.integrator.scheme).omega_dt


def mode_dt(scene: Scene, mode: str) -> float:
    """The step a settle mode runs at: the paper's (protocol.paper_dt) in paper mode, else integrator.dt."""
    return scene.protocol.paper_dt if mode == "paper" else scene.integrator.dt


def strain_systems(
    scene: Scene,
    variants: list[Variant] | None = None,
    config_field: Callable[[int], str] | None = None,
    rest: np.ndarray | None = None,
) -> tuple[Lattice, list[SystemSpec]]:
    """One system per variant x strain, variants outer, in the order given.

    ``config_field(k)`` names the scene field of variant k in an error (default: the
    assembly's ``config`` or ``configs[k]``). ``rest`` (protocol.strain_origin = "rest"): the rest
    length L*_k of each variant (:mod:`taigran.protocols.rest`); variant k's systems are then set at
    L = L*_k (1 + e) for each listed strain e (label ``strain`` = e, ``L`` = that length,
    ``lattice_strain`` = L / L0 - 1, the strain ``strained_positions`` applies). Without it,
    L = L0 (1 + s) as always.
    """
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    variants = variants if variants is not None else default_variants(scene)
    ends = lattice.left | lattice.right
    hold = np.where(ends, CLAMP if proto.ends == "clamp" else HOLD_X, 0)
    end = np.where(lattice.left, LEFT_END, np.where(lattice.right, RIGHT_END, NOT_END))
    if config_field is None:
        config_field = (lambda k: f"assembly.configs[{k}]") if asm.configs else (lambda k: "assembly.config")
    specs = []
    for k, var in enumerate(variants):
        field_name = config_field(k)
        try:
            types = parse_config(var.config, lattice, field_name)
        except InputError as exc:
            raise InputError(exc.field, exc.value, exc.valid, scene.source) from None
        for s in proto.strains:
            label = {**var.label, "config": var.config, "strain": float(s), "variant": k}
            s_lattice = s
            if rest is not None:
                length = float(rest[k]) * (1.0 + s)
                s_lattice = length / lattice.L0 - 1.0
                label.update(L=length, lattice_strain=s_lattice, L_star=float(rest[k]))
            positions = strained_positions(lattice, s_lattice, proto.start)
            if getattr(proto, "perturb", 0.0) > 0:  # one draw per (seed, configuration, strain): not per batch slot
                key = [asm.seed, zlib.crc32(var.config.encode()), int(np.float64(s).view(np.uint64))]
                rng = np.random.default_rng(key)
                positions[hold == 0] += proto.perturb * lattice.diameter * rng.standard_normal(((hold == 0).sum(), 2))
            specs.append(
                SystemSpec(
                    positions,
                    types,
                    var.model,
                    hold=hold,
                    end=end,
                    label=label,
                    hold_angle=ends if var.model.rotates and getattr(proto, "end_angles", "free") == "held" else None,
                )
            )
    return lattice, specs


@dataclass
class Measured:
    """Per-system end forces and settle status after one settle mode."""

    F: np.ndarray
    F_left: np.ndarray
    F_right: np.ndarray
    settled: np.ndarray
    settle_time: list
    settle_steps: np.ndarray
    residual: np.ndarray
    kinetic: np.ndarray
    status: list[str]
    error: Exception | None = None  # the first divergence, raised once the results are written
    engine: str = "BatchedEngine"
    layout: str = ""  # the engine's loop layout, and for the register layout its step kernel
    steps: int = 0  # steps taken by the furthest system
    grain_steps_per_s: float = 0.0  # over the stepping alone, all systems together
    bytes_per_grain: float | None = None
    memory_per_grain: dict | None = None  # the grains layout's bytes per grain by part (engine.memory_per_grain)
    positions: np.ndarray | None = None  # (B, N, 2) settled positions (None above CONTACT_COUNT_MAX_N grains)
    contacts: np.ndarray | None = None  # (B,) pairs in contact (distance < D) in each settled state
    # Paper mode only (else None): F over the last PAPER_SAMPLE_FRACTION of the run, one sample every
    # PAPER_SAMPLE_INTERVAL steps (taigran.observers.sampling). F_mean is its time average, F_se that
    # average's batch-means error, F_std the spread of one sample (the error of the final F); F_samples
    # how many samples the batch means used. NaN (0 samples) where diverged or too few samples.
    F_mean: np.ndarray | None = None
    F_se: np.ndarray | None = None
    F_std: np.ndarray | None = None
    F_samples: np.ndarray | None = None
    F_batch_corr: np.ndarray | None = None  # lag-1 correlation of the batch averages (NaN: unknown)
    F_left_mean: np.ndarray | None = None  # the time averages of each end's force over every sample (F_mean's
    # batch means may leave out the first few)
    F_right_mean: np.ndarray | None = None


# Contacts are counted in NumPy from all pairs: up to this many grains per system.
CONTACT_COUNT_MAX_N = 2000
# The paper mode's F series: a sample every this many steps over the last this fraction of the run
# (at paper_dt = 1e-3 and t_paper = 50: t = 40..50, 101 samples; 10 batches of 10).
PAPER_SAMPLE_INTERVAL = 100
PAPER_SAMPLE_FRACTION = 0.2


def settle_and_measure(
    scene: Scene,
    specs: list[SystemSpec],
    mode: str,
    observers: list[Attached] | None = None,
    resume: dict | None = None,
    label: str | None = None,
) -> Measured:
    """Run one batch in one settle mode (md, fire or paper) and measure F on the end columns.

    ``resume`` is a checkpoint of the same batch in the same mode (the engine's, and in
    fire mode the minimiser's too); ``label`` names the stage in progress reports. On
    Ctrl-C / SIGTERM it raises RunInterrupted carrying the batch's checkpoint and the
    measurement of the systems already finished (the others as null).
    """
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    dt = mode_dt(scene, mode)
    if observers:  # say at once that a stage starts: building the engine compiles kernels too
        announce(observers, label or LABELS[mode if proto.steps <= 0 else "steps"], len(specs),
                 "iteration" if mode == "fire" and proto.steps <= 0 else "step")  # fmt: skip
    sim = make_engine(scene, specs, dt)
    if resume is not None and (mode != "fire" or proto.steps > 0):
        sim.restore(resume)
    try:
        t0 = time.perf_counter()
        m = _settle(scene, sim, specs, mode, observers, resume, label)
        run_s = time.perf_counter() - t0
        steps = sim.steps
        m.engine = type(sim).__name__
        m.layout = sim.plan.label
        m.steps = int(steps.max())
        m.grain_steps_per_s = float(steps.sum() * sim.N / run_s) if run_s > 0 else 0.0
        m.bytes_per_grain = getattr(sim, "bytes_per_grain", None)
        m.memory_per_grain = sim.memory_per_grain() if hasattr(sim, "memory_per_grain") else None
        return m
    except interrupts.RunInterrupted as exc:
        exc.state["partial"] = _measure(sim, proto, mode, dt, None, interrupted=True)
        raise


# What progress reports call each settle mode's stage (``steps``: a fixed number of steps, any mode).
LABELS = {
    "steps": "strain (fixed steps)",
    "paper": "strain (paper, fixed t)",
    "md": "strain (settling)",
    "fire": "strain (FIRE)",
}


def _settle(scene: Scene, sim: Simulation, specs, mode: str, observers, resume=None, label=None) -> Measured:
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    dt = mode_dt(scene, mode)
    criteria = SettleCriteria(proto.force_tol, proto.kinetic_tol, proto.check_every, proto.settle_energy_rise())
    fire = None
    if proto.steps > 0:  # throughput: a fixed number of steps, no settle checks
        drive(sim, proto.steps, None, observers, proto.chunk_steps, label or LABELS["steps"], raise_on_diverge=False)
    elif mode == "paper":
        steps = int(round(proto.t_paper / dt))
        sampler = EndForceSampler(steps, PAPER_SAMPLE_INTERVAL, PAPER_SAMPLE_FRACTION)
        if resume is not None:  # the samples taken before the interruption (they travel in the engine's checkpoint)
            sampler.restore(resume)
        watch = [*(observers or []), sampler.attached(int(sim.steps.max()))]
        try:
            drive(sim, steps, None, watch, proto.chunk_steps, label or LABELS["paper"], raise_on_diverge=False)
        except interrupts.RunInterrupted as exc:
            if exc.state.get("sim") is not None:  # the driver stops before its observers: a sample may be due
                sampler(sim)
                exc.state["sim"].update(sampler.to_arrays())
            raise
        m = _measure(sim, proto, mode, dt, None)
        _add_series(m, sampler)
        return m
    elif mode == "md":
        steps = int(math.ceil(proto.t_final / dt))
        drive(sim, steps, criteria, observers, proto.chunk_steps, label or LABELS["md"], raise_on_diverge=False)
    else:
        fire = fire_for(sim, dt, proto.force_tol)
        if resume is not None:  # the minimiser's state and the engine's, where the interruption left them
            fire.restore(resume)
        drive(fire, int(math.ceil(proto.t_final / dt)), None, observers, proto.chunk_steps, label or LABELS["fire"])
        fire.finish()
    return _measure(sim, proto, mode, dt, fire)


def _add_series(m: Measured, sampler: EndForceSampler) -> None:
    """The paper mode's F series statistics into ``m`` (NaN where the system's F is null or too few samples)."""
    stats = sampler.stats()
    B = m.F.size
    stats = [stats[b] if b < len(stats) and np.isfinite(m.F[b]) else None for b in range(B)]
    get = lambda name: np.array([np.nan if st is None else getattr(st, name) for st in stats], float)  # noqa: E731
    m.F_mean, m.F_se, m.F_std = get("mean"), get("se"), get("std")
    m.F_samples = np.array([0 if st is None else st.n for st in stats], np.int64)
    m.F_batch_corr = np.array([np.nan if st is None or st.batch_corr is None else st.batch_corr for st in stats])
    side_mean = lambda f: np.array([np.nan if st is None else float(np.mean(f(b))) for b, st in enumerate(stats)])  # noqa: E731
    m.F_left_mean, m.F_right_mean = side_mean(sampler.f_left), side_mean(sampler.f_right)


# How much binding_tension shrinks the grains: far below any gap a settled or strained strip has, so no pair
# touches, and far above the underflow of D^2. With a cutoff (in diameters) the shrink is what keeps the cutoff
# scaled up by as much within its range (model.MAX_CUTOFF).
BINDING_ONLY_SHRINK = 1e-6


def binding_tension(scene: Scene, specs: list[SystemSpec], positions: np.ndarray) -> np.ndarray:
    """Per system, the end columns' tension (F_left - F_right) / 2 from the binding alone at ``positions``
    (B, N, 2): the engine's own pair loop over the same grains shrunk so that none touch (every contact force
    is exactly zero) while the binding, k b_i b_j / r^2, is unchanged (a cutoff, in diameters, is scaled up
    by as much). NaN where a position is not finite. An InputError where two grains lie closer than the
    shrunk diameter (none that a strip can settle to)."""
    from ..model import MAX_CUTOFF

    ok = np.isfinite(positions).all(axis=(1, 2))
    shrunk = []
    for spec, pos, good in zip(specs, positions, ok, strict=True):
        m = spec.model
        shrink = BINDING_ONLY_SHRINK if m.cutoff is None else max(BINDING_ONLY_SHRINK, m.cutoff / MAX_CUTOFF)
        x = pos if good else spec.positions
        gaps = np.linalg.norm(x[:, None] - x[None, :], axis=-1)[np.triu_indices(len(x), 1)]
        reach = spec.grain_diameters().max() * shrink
        if gaps.size and gaps.min() <= reach:
            raise InputError("protocol.binding_force", True, f"grains farther apart than {reach:g} "
                             f"(two lie {gaps.min():.3g} apart: the binding alone cannot be separated)")  # fmt: skip
        small = dataclasses.replace(m, diameter=m.diameter * shrink,
                                    cutoff=None if m.cutoff is None else m.cutoff / shrink)  # fmt: skip
        own = None if spec.diameters is None else spec.grain_diameters() * shrink  # (each grain's own, if it has one)
        shrunk.append(dataclasses.replace(spec, positions=x, model=small, diameters=own))
    d = make_engine(scene, shrunk, energy_guard=None).diagnostics()
    return np.where(ok, (d.f_left - d.f_right) / 2, np.nan)


def _measure(sim: Simulation, proto, mode: str, dt: float, fire, interrupted: bool = False) -> Measured:
    d = sim.diagnostics()
    if mode == "fire":
        settled = fire.converged if fire is not None else np.zeros(sim.B, bool)
        settle_steps = fire.iterations if fire is not None else np.zeros(sim.B, np.int64)
        settle_time = [None] * sim.B
        d.status = ["settled" if ok else "capped" for ok in settled]
    else:
        if mode == "md":
            settled = np.array([s == "settled" for s in d.status])
        else:
            settled = (d.residual < proto.force_tol) & (d.kinetic < proto.kinetic_tol)
        settle_steps = np.where(settled, d.steps, -1) if mode == "md" else d.steps
        settle_time = [float(t) if ok else None for t, ok in zip(d.steps * dt, settled, strict=True)]
    error = None
    try:
        sim.raise_if_diverged()
    except SimulationDiverged as exc:
        error = exc
    if interrupted:
        d.status = ["interrupted" if st in ("running", "capped") or mode == "fire" else st for st in d.status]
        if mode != "md":  # paper and fire systems are only done when the whole batch is
            settled = np.zeros(sim.B, bool)
    positions = contacts = None
    if sim.N <= CONTACT_COUNT_MAX_N:
        positions = sim.positions()
        contacts = np.array(
            [analysis.count_contacts(positions[b], sim.systems[b].model.diameter) for b in range(sim.B)]
        )
    bad = np.array([st in ("diverged", "interrupted") for st in d.status])
    # A diverged system's numbers mean nothing: they are written as null, never as NaN or garbage.
    nan_if_bad = lambda a: np.where(bad, np.nan, a)  # noqa: E731
    return Measured(
        F=nan_if_bad((d.f_left - d.f_right) / 2),
        F_left=nan_if_bad(d.f_left),
        F_right=nan_if_bad(d.f_right),
        settled=settled,
        settle_time=settle_time,
        settle_steps=np.asarray(settle_steps),
        residual=nan_if_bad(d.residual),
        kinetic=nan_if_bad(d.kinetic),
        status=d.status,
        error=error,
        positions=positions,
        contacts=contacts,
    )


def paper_intervals(lattice: Lattice, specs: list[SystemSpec], m: Measured, A0: float) -> list[dict]:
    """Per variant (as :func:`fit_variants` orders them): Eq. 15 with a 95% interval on Y1 in the paper mode.

    ``Y1_interval``: :func:`taigran.uncertainty.fit_with_interval` on the time-averaged F (``F_mean``)
    with its batch-means error; ``Y1_final_interval``: on the final F (what ``Y1`` is) with the spread of
    one sample (``F_std``) as its error. ``determined`` is the first's: False when its 95% interval of
    (L0/A0) dF/dL includes zero. All three None where fewer than two lengths have a series.
    """
    from ..uncertainty import fit_with_interval

    variant = np.array([s.label["variant"] for s in specs])
    L = system_lengths(lattice, specs)
    out = []
    for v in dict.fromkeys(variant.tolist()):
        idx = np.flatnonzero(variant == v)
        ok = idx[np.isfinite(m.F_mean[idx]) & np.isfinite(m.F_se[idx]) & np.isfinite(m.F[idx])]
        if np.unique(L[ok]).size < 2:
            out.append({"Y1_interval": None, "Y1_final_interval": None, "determined": None})
            continue
        mean = fit_with_interval(L[ok], m.F_mean[ok], m.F_se[ok], lattice.L0, A0)
        final = fit_with_interval(L[ok], m.F[ok], m.F_std[ok], lattice.L0, A0)
        out.append({"Y1_interval": mean.to_dict(), "Y1_final_interval": final.to_dict(), "determined": mean.determined})
    return out


def system_lengths(lattice: Lattice, specs: list[SystemSpec]) -> np.ndarray:
    """The end columns' x distance L each system is held at: L0 (1 + s), or the label's ``L`` (rest origin)."""
    return np.array([s.label["L"] if "L" in s.label else lattice.L0 * (1 + s.label["strain"]) for s in specs])


def fit_variants(
    lattice: Lattice,
    specs: list[SystemSpec],
    F: np.ndarray,
    A0: float,
    F_right: np.ndarray | None = None,
    contacts: np.ndarray | None = None,
    kink_tol: float | None = None,
) -> list[dict]:
    """One Eq. 15 fit per variant over its strains; diverged systems (F = NaN) drop out.

    F is the tension (F_left - F_right) / 2. With ``F_right`` each fit also holds ``Y1_right``,
    ``slope_right``, ``r2_right``: Eq. 15 with F = F_right, the x-force the rest of the strip exerts
    on the right end column (negative under tension, so at equilibrium, F_left = -F_right, Y1_right =
    -Y1: positive where the tension falls as L grows, as on the gap branch beyond the kink). With
    ``kink_tol`` each fit says whether its window stays in one regime (``regime``, ``crosses_kink``,
    ``contacts``, ``slopes``: :func:`taigran.analysis.window_regime`). A variant set at lengths from
    its rest length holds ``L_star`` and ``strain_origin``.
    """
    variant = np.array([s.label["variant"] for s in specs])
    L = system_lengths(lattice, specs)
    counted = kink_tol is not None and contacts is not None
    n_bonds = analysis.count_contacts(lattice.positions, lattice.diameter, 1e-9) if counted else 0
    fits = []
    for v in dict.fromkeys(variant.tolist()):
        idx = np.flatnonzero(variant == v)
        analysis.check_lengths(L[idx])
        head = {"config": specs[idx[0]].label["config"], "C": concentration(specs[idx[0]].types)}
        ok = idx[np.isfinite(F[idx])]
        if np.unique(L[ok]).size < 2:
            empty = dict.fromkeys(("Y1", "slope", "intercept", "r2"))
            fits.append({**head, **empty, "L0": lattice.L0, "A0": A0, "n_points": int(ok.size)})
            continue
        fit = {**head, **analysis.fit_modulus(L[ok], F[ok], lattice.L0, A0).to_dict()}
        if F_right is not None and np.all(np.isfinite(F_right[ok])):
            right = analysis.fit_modulus(L[ok], F_right[ok], lattice.L0, A0)
            fit.update(Y1_right=right.Y1, slope_right=right.slope, r2_right=right.r2)
        if "L_star" in specs[idx[0]].label:
            fit.update(strain_origin="rest", L_star=specs[idx[0]].label["L_star"])
        if kink_tol is not None:
            c = None if contacts is None else contacts[ok]
            fit.update(analysis.window_regime(L[ok], F[ok], c, n_bonds, kink_tol))
        fits.append(fit)
    return fits


def unsettled_notes(m: Measured, proto: StrainProtocol, mode: str) -> list[str]:
    notes = []
    n_div = sum(st == "diverged" for st in m.status)
    if n_div:
        notes.append(f"{mode}: {n_div} of {len(m.status)} systems DIVERGED: {m.error}")
    n_bad = int((~m.settled).sum()) - n_div
    if not n_bad:
        return notes
    return notes + [
        f"{mode}: {n_bad} of {m.settled.size} systems did not meet the settle tolerances "
        f"(residual < {proto.force_tol:g}, kinetic < {proto.kinetic_tol:g}); their F is not static."
    ]


def truncation_of(scene: Scene, lattice: Lattice) -> dict | None:
    if scene.model.cutoff is None:
        return None
    from ..physics.truncation import truncation_report

    return truncation_report(scene.model, scene.model.cutoff, size=lattice.L0)
