"""Packings of unequal grains: deposited, settled under the model's own forces, and measured.

One system per seed (``protocol.seeds``), all in one engine batch. Each draws ``protocol.grains`` diameters
(``protocol.distribution``, in units of ``model.diameter``; :func:`taigran.packing.draw_diameters`) and deposits
them between side walls ``protocol.width`` apart onto a floor (:func:`taigran.packing.deposit`; the walls and floor
exist only while the packing is made). It numbers them by strips one D wide, bottom up, as the lattices are
numbered (:func:`taigran.packing.strip_order`: the grains layout steps them faster), makes
``protocol.concentration`` of them (or ``protocol.interstitials``) interstitials and gives each the mass
``protocol.density`` x its area (default: the density at which a grain of ``model.diameter`` has ``model.mass``).
Then, with ``protocol.settle = "fire"``, every grain free, FIRE settles the batch under the contact and the binding
to ``protocol.force_tol`` (capped at ``protocol.t_final``), as the strain experiment settles its blocks.

Reported for each packing, as deposited and as settled: its packing fraction in the interior window
(:func:`taigran.packing.interior_window`: ``protocol.margin`` largest diameters in from the sides, the bottom and
the lowest point of the free surface) and its coordination number (contacts per grain, and without the rattlers).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import interrupts, io, packing
from ..config import MAX_GRAINS, MAX_I32, ProtocolSection, Scene
from ..engine import SystemSpec
from ..errors import InputError
from ..model import I
from ..observers import Attached
from ..physics import timestep
from ..run import announce, drive
from ..validators import at_least, choice, positive
from .base import ProtocolSpec
from .pull import dash_or
from .settle import fire_for, make_engine

# FIRE's largest step as a fraction of the lightest grains' contact time: a fifth (the strain experiment takes a tenth)
# settles the pack scene's three deposits in 8,803 to 12,709 iterations against 18,599 to 33,132 (a third: 6,047
# to 16,164), to the same spread of packing fractions (2026-12-25)
FIRE_DT_MAX_PER_CONTACT = 5
# FIRE's iterations to settle a deposit, over the square root of its grains (the slowest packing of a batch sets the
# batch's; measured on the pack scene at FIRE_DT_MAX_PER_CONTACT, 2026-12-25: 60 grains 2,173 and 5,140, 400 grains
# 8,803 to 23,031 over the scene's distributions)
FIRE_ITERATIONS_PER_ROOT_GRAIN = 1000
# Contacts are counted at this factor over their contact distance: a deposit's grains touch their supports only to
# rounding (and so do a settled packing's, where nothing compresses them: no binding)
TOUCH = 1 + 1e-9


@dataclass
class PackProtocol(ProtocolSection):
    kind: str = "pack"
    grains: int = 400  # per packing
    width: float = 20.0  # between the deposition's side walls, in units of model.diameter
    distribution: str = "uniform"  # mono | list | uniform | normal | lognormal (packing.DISTRIBUTIONS)
    sizes: list[float] = field(default_factory=list)  # distribution = "list": the diameters drawn from (units of D)
    size_mean: float = 1.0  # mono: the diameter; normal, lognormal: the mean (units of D)
    size_std: float = 0.1  # normal, lognormal: the standard deviation (units of D)
    size_min: float = 0.8  # uniform: the range; normal, lognormal: the bounds (units of D)
    size_max: float = 1.2
    density: float | None = None  # mass per unit area; None: model.mass / (pi model.diameter^2 / 4)
    concentration: float = 0.0  # interstitials: C = N_I / (N_A + N_I) (Eq. 13) ...
    interstitials: int | None = None  # ... or their number
    seeds: list[int] = field(default_factory=lambda: [0])  # one packing per seed, one batch
    settle: str = "fire"  # fire: settle under the model's forces | none: the deposit as it is
    force_tol: float = 1e-7
    t_final: float = 5000.0
    chunk_steps: int = 20000
    margin: float = 2.0  # the measured window's distance from the packing's edges, in largest diameters

    def validate(self, src):
        at_least(self, "grains", 2, src)
        if self.grains > MAX_GRAINS:
            raise InputError("protocol.grains", self.grains, f"at most {MAX_GRAINS:,} grains", src)
        choice(self, "distribution", packing.DISTRIBUTIONS, src)
        choice(self, "settle", ("fire", "none"), src)
        for name in ("width", "force_tol", "t_final", "margin"):
            positive(self, name, src)
        at_least(self, "chunk_steps", 1, src)
        if not self.seeds or any(not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in self.seeds):
            raise InputError("protocol.seeds", self.seeds, "a list of integers >= 0 (one packing each)", src)
        if len(set(self.seeds)) != len(self.seeds):
            raise InputError("protocol.seeds", self.seeds, "seeds that differ (two equal seeds make one packing)", src)
        if not 0 <= self.concentration <= 1:
            raise InputError("protocol.concentration", self.concentration, "a fraction from 0 to 1", src)
        if self.interstitials is not None and not 0 <= self.interstitials <= self.grains:
            raise InputError("protocol.interstitials", self.interstitials, f"a count from 0 to {self.grains}", src)
        if self.interstitials is not None and self.concentration != 0:
            raise InputError("protocol.interstitials", self.interstitials,
                             "unset where protocol.concentration is set (one of the two says how many)",
                             src)  # fmt: skip
        if self.density is not None:
            positive(self, "density", src)
        self._validate_sizes(src)

    def _validate_sizes(self, src) -> None:
        """A distribution with no positive sizes, or bounds it cannot meet, is refused before work."""
        packing.check_sizes(self.distribution, self.size_mean, self.size_std, self.size_min, self.size_max,
                            self.sizes, "protocol", src)  # fmt: skip

    def size_bounds(self) -> tuple[float, float]:
        """The smallest and largest diameter a packing may draw (units of D)."""
        if self.distribution == "list":
            return min(self.sizes), max(self.sizes)
        if self.distribution == "mono":
            return self.size_mean, self.size_mean
        return self.size_min, self.size_max

    def validate_scene(self, scene: Scene) -> None:
        m = scene.model
        if m.normal != "linear" and self.size_bounds() != (1.0, 1.0):
            raise InputError("model.normal", m.normal, '"linear" for grains of diameters other than model.diameter '
                             "(this law's stiffness is set for two grains of model.diameter)",
                             scene.source)  # fmt: skip
        if self.width < self.size_bounds()[1]:
            raise InputError("protocol.width", self.width, f"at least the largest diameter, {self.size_bounds()[1]:g}",
                             scene.source)  # fmt: skip
        # the lightest grain sets the step: checked here, before any work, as the loader checks model.mass
        timestep.check([timestep.case(scene.integrator.dt, m, self.lightest(m))], scene.integrator.scheme,
                       scene.integrator.dt_check, source=scene.source, warn=False)  # fmt: skip
        if math.ceil(self.t_final / scene.integrator.dt) > MAX_I32:
            raise InputError("protocol.t_final", self.t_final, f"at most {MAX_I32} steps of integrator.dt",
                             scene.source)  # fmt: skip

    def mass_density(self, model) -> float:
        return self.density if self.density is not None else model.mass / (math.pi * model.diameter**2 / 4)

    def lightest(self, model) -> float:
        d = self.size_bounds()[0] * model.diameter
        return self.mass_density(model) * math.pi * d * d / 4

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        return len(self.seeds), self.grains

    def stages(self, scene: Scene) -> list:
        if self.settle == "none":
            return []
        from ..estimate import Stage

        cap = math.ceil(self.t_final / scene.integrator.dt)
        typical = round(FIRE_ITERATIONS_PER_ROOT_GRAIN * math.sqrt(self.grains))
        return [Stage("pack (FIRE)", len(self.seeds), self.grains, cap, scene.model.cutoff, True, min(cap, typical),
                      rotating=False)]  # fmt: skip


@dataclass
class Made:
    """One packing as deposited: its seed, grains and their sizes, masses and types."""

    seed: int
    positions: np.ndarray
    diameters: np.ndarray
    masses: np.ndarray
    types: np.ndarray


def make_packing(scene: Scene, seed: int) -> Made:
    """The deposited packing of one seed (module docstring): the same numbers for the same scene and seed."""
    proto: PackProtocol = scene.protocol  # type: ignore[assignment]
    D = scene.model.diameter
    rng = np.random.default_rng(seed)
    d = D * packing.draw_diameters(proto.grains, rng, proto.distribution, proto.size_mean, proto.size_std,
                                   proto.size_min, proto.size_max, proto.sizes, source=scene.source)  # fmt: skip
    x = packing.deposit(d, proto.width * D, rng)
    order = packing.strip_order(x, D)  # numbered as the lattices are: by strips one D wide, bottom up
    x, d = x[order], d[order]
    types = packing.assign_types(proto.grains, rng, proto.concentration, proto.interstitials)
    return Made(seed, x, d, proto.mass_density(scene.model) * math.pi * d * d / 4, types)


def measure(x: np.ndarray, d: np.ndarray, margin: float, touch: float = 1.0) -> dict:
    """A packing's packing fraction in its interior window and its coordination, its contacts counted at ``touch``
    times their contact distance (a deposit's grains touch their supports only to rounding)."""
    window = packing.interior_window(x, d, margin)
    c = packing.coordination(x, d * touch)
    phi = packing.packing_fraction(x, d, window)
    return {"packing_fraction": None if math.isnan(phi) else phi, "window": list(window), "contacts": c.contacts,
            "Z": c.Z, "Z_mechanical": None if math.isnan(c.Z_mechanical) else c.Z_mechanical,
            "rattlers": c.rattlers}  # fmt: skip


@dataclass
class PackResult:
    """Per packing (``systems``): its sizes and types, and its measures as deposited and as settled."""

    systems: list[dict]
    grains: int
    width: float
    distribution: str
    settle: str
    wall_s: float = 0.0
    complete: bool = True
    positions: list = field(default_factory=list, repr=False)  # (B, N, 2): the final positions (packing.csv)
    diameters: list = field(default_factory=list, repr=False)
    masses: list = field(default_factory=list, repr=False)
    types: list = field(default_factory=list, repr=False)
    notes: list[str] = field(default_factory=list)
    conventions: str = (
        "lengths in the model's units; packing_fraction = the discs' area inside the window (x0, y0, x1, y1) over "
        "its area; Z = 2 contacts / grains, a contact a pair closer than (1 + 1e-9) (d_i + d_j) / 2 (deposited "
        f"grains touch their supports to rounding); Z_mechanical the "
        f"same without the rattlers (fewer than {packing.RATTLER_CONTACTS} contacts, removed until none is left)"
    )

    def to_dict(self) -> dict:
        out = asdict(self)
        for name in ("positions", "diameters", "masses", "types"):
            out.pop(name)
        return out

    def summary(self) -> str:
        num = dash_or
        lines = [f"{'seed':>6}{'grains':>8}{'I':>6}{'phi (deposited)':>17}{'phi':>9}{'Z':>8}{'Z_mech':>8}"
                 f"{'rattlers':>10}  settled"]  # fmt: skip
        for sy in self.systems:
            dep, now = sy["deposited"], sy["settled"] or sy["deposited"]
            ok = "-" if sy["settled"] is None else ("yes" if sy["settled"]["converged"] else "no")
            phi, z_mech = num(now["packing_fraction"], ".4f"), num(now["Z_mechanical"], ".3f")
            lines.append(f"{sy['seed']:>6}{sy['grains']:>8}{sy['interstitials']:>6}"
                         f"{num(dep['packing_fraction'], '.4f'):>17}{phi:>9}{now['Z']:>8.3f}{z_mech:>8}"
                         f"{now['rattlers']:>10}  {ok}")  # fmt: skip
        lines.append(f"{self.grains} grains a packing, {self.distribution} sizes, deposited between walls "
                     f"{self.width:g} apart"
                     + ("" if self.settle == "none" else ", settled by FIRE"))  # fmt: skip
        return "\n".join(lines + self.notes)

    def write(self, out_dir: Path, scene: Scene) -> None:
        """packing.csv (every grain of every packing, where it ended) and, unless output.plot = false, packing.png."""
        cols: dict[str, list] = {"seed": [], "grain": [], "x": [], "y": [], "diameter": [], "mass": [], "type": []}
        names = {0: "A", 1: "E", 2: "I"}
        for sy, x, d, m, t in zip(self.systems, self.positions, self.diameters, self.masses, self.types, strict=True):
            n = len(d)
            cols["seed"] += [sy["seed"]] * n
            cols["grain"] += list(range(n))
            cols["x"] += [float(v) for v in np.asarray(x)[:, 0]]
            cols["y"] += [float(v) for v in np.asarray(x)[:, 1]]
            cols["diameter"] += [float(v) for v in d]
            cols["mass"] += [float(v) for v in m]
            cols["type"] += [names[int(v)] for v in t]
        io.write_csv(out_dir / "packing.csv", cols)
        if scene.output.plot and self.systems:
            plot_packing(self, out_dir / "packing.png")


def plot_packing(result: PackResult, path) -> None:
    """The first packing's grains to scale, coloured by type, with its measured window; every packing's sizes."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle, Rectangle

    from ..plots import plt, save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5), dpi=120, gridspec_kw={"width_ratios": [2.2, 1]})
    x, d, t = np.asarray(result.positions[0]), np.asarray(result.diameters[0]), np.asarray(result.types[0])
    discs = [Circle(p, 0.5 * di) for p, di in zip(x, d, strict=True)]
    colors = np.where(t == I, "#d95f02", "#1b9e77")
    a.add_collection(PatchCollection(discs, facecolors=colors, edgecolors="k", linewidths=0.2))
    sy = result.systems[0]
    measured = sy["settled"] or sy["deposited"]
    x0, y0, x1, y1 = measured["window"]
    a.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", lw=1.0, ec="C3"))
    a.set_aspect("equal")
    a.autoscale_view()
    phi = measured["packing_fraction"]
    a.set_title(f"seed {sy['seed']}: phi = {dash_or(phi, '.4f')} in the dashed window, Z = {measured['Z']:.3f}"
                "  (A green, I orange)", fontsize=9)  # fmt: skip
    for k, dk in enumerate(result.diameters):
        b.hist(np.asarray(dk), bins=30, histtype="step", label=f"seed {result.systems[k]['seed']}")
    b.set_xlabel("diameter")
    b.set_ylabel("grains")
    b.set_title(f"sizes ({result.distribution})", fontsize=9)
    if len(result.diameters) <= 8:
        b.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def pack(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> PackResult:
    """Deposit one packing per seed, settle the batch by FIRE (``protocol.settle``), measure (module docstring)."""
    proto: PackProtocol = scene.protocol  # type: ignore[assignment]
    start = time.perf_counter()
    resume = resume or {}
    made = [make_packing(scene, s) for s in proto.seeds]
    systems = []
    for mk in made:
        d = mk.diameters
        n_i = int(np.count_nonzero(mk.types == I))
        systems.append({"seed": mk.seed, "grains": len(d), "interstitials": n_i, "C": n_i / len(d),
                        "diameter": {"min": float(d.min()), "max": float(d.max()), "mean": float(d.mean()),
                                     "std": float(d.std())},
                        "deposited": measure(mk.positions, d, proto.margin, TOUCH), "settled": None})  # fmt: skip
    final = [mk.positions for mk in made]
    if proto.settle == "fire":
        specs = [SystemSpec(mk.positions.copy(), mk.types, scene.model, label={"seed": mk.seed},
                            diameters=mk.diameters, masses=mk.masses) for mk in made]  # fmt: skip
        dt = scene.integrator.dt
        if observers:
            announce(observers, f"pack (FIRE, {len(specs)} packings)", len(specs), "iteration")
        sim = make_engine(scene, specs, dt)
        fire = fire_for(sim, dt, proto.force_tol, FIRE_DT_MAX_PER_CONTACT)
        if resume.get("sim") is not None:
            fire.restore(resume["sim"])
        try:
            drive(fire, int(math.ceil(proto.t_final / dt)), None, observers, proto.chunk_steps, "pack (FIRE)")
        except interrupts.RunInterrupted as exc:
            exc.state["meta"] = {"stage": "pack"}
            raise
        fire.finish()
        final = list(sim.positions())
        residual = sim.diagnostics().residual
        for b, sy in enumerate(systems):
            sy["settled"] = {**measure(final[b], made[b].diameters, proto.margin, TOUCH),
                             "converged": bool(fire.converged[b]), "iterations": int(fire.iterations[b]),
                             "residual": float(residual[b])}  # fmt: skip
    notes = [f"seed {sy['seed']}: FIRE did not reach force_tol = {proto.force_tol:g} by t_final = {proto.t_final:g}"
             for sy in systems if sy["settled"] is not None and not sy["settled"]["converged"]]  # fmt: skip
    return PackResult(systems=systems, grains=proto.grains, width=proto.width * scene.model.diameter,
                      distribution=proto.distribution, settle=proto.settle, wall_s=time.perf_counter() - start,
                      positions=[np.asarray(x).tolist() for x in final],
                      diameters=[mk.diameters.tolist() for mk in made], masses=[mk.masses.tolist() for mk in made],
                      types=[mk.types.tolist() for mk in made], notes=notes)  # fmt: skip


PROTOCOL = ProtocolSpec("pack", PackProtocol, pack)
