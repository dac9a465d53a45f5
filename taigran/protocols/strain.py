"""The strain experiment: F(L) of a strip held at several lengths L = L0 (1 + s), and Y1 by Eq. 15."""

from __future__ import annotations

import dataclasses
import math
import time
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import analysis, interrupts, io
from ..config import MAX_I32, MAX_STEPS, ProtocolSection, Scene
from ..errors import InputError
from ..lattice import Lattice, parse_config
from ..observers import Attached
from ..physics import timestep
from ..validators import at_least, at_most, choice, positive
from .base import ProtocolSpec
from .settle import (
    CONTACT_COUNT_MAX_N,
    PAPER_SAMPLE_FRACTION,
    Measured,
    default_variants,
    fit_variants,
    mode_dt,
    omega_dt_of,
    one_config_points,
    paper_intervals,
    settle_and_measure,
    settle_stages,
    strain_systems,
    system_lengths,
    truncation_of,
    unsettled_notes,
    variant_count,
)

# The settle tolerances' defaults (also those of scenes/strain.toml) and what float32 can meet.
# Measured on the strain scene in f32 (6 strains, dt = 1e-2, checks every 100 steps, t = 3000):
# round-off keeps the largest residual force at 3e-6 to 5e-5 (median per system; single checks dip
# to 1e-6) and the kinetic energy at 4e-11 to 5e-10, so 1e-7 / 1e-14 are never met and the run goes
# to the step cap. 1e-5 / 1e-9 settled every system of four configurations (000 00 000 00 000 00,
# 000 10 100 10 000 00, 000 11 111 11 000 00, 000 10 011 10 000 00) by t = 760 (f64: 309), Y1
# within 1e-4 of f64's for the first; 3e-6 left one system of six unsettled at the cap, 1e-6 five,
# and a kinetic tolerance of 3e-11 all six. FIRE in f32 stalls higher: at force_tol = 1e-5 one system
# of six stopped at a residual of 1.2e-5 after 500000 iterations; 3e-5 converged every system of
# three configurations (Y1 41.476, 42.349, 33.940 against MD's 41.467, 42.353, 33.959 at 1e-5).
F64_TOLS = {"force_tol": 1e-7, "kinetic_tol": 1e-14}
F32_TOLS = {"force_tol": 1e-5, "kinetic_tol": 1e-9}
F32_FIRE_FORCE_TOL = 3e-5
# What float32 leaves, by settle mode ("md" also for the paper mode; FIRE does not use kinetic_tol).
F32_FLOORS = {
    "md": {
        "force_tol": "the largest residual force of a settled strip at 3e-6 to 5e-5",
        "kinetic_tol": "the kinetic energy at 4e-11 to 5e-10",
    },
    "fire": {
        "force_tol": "the residual force FIRE reaches at up to 1.2e-5 (it stalls there)",
        "kinetic_tol": "the kinetic energy at 4e-11 to 5e-10",
    },
}


# The largest start perturbation (protocol.perturb, in diameters): a probe of round-off-sized doubts, not a
# way to shuffle the lattice (0.1 D moves grains by a tenth of their size, past any reading of "affine").
MAX_PERTURB = 0.1

# Strain windows by name (protocol.window): what the strains are relative to, and the strains. Measured on
# the all-adhesive strip (2026-12-14, FIRE): the binding pulls the rest length L* to L0 (1 - 6.2e-4); from
# L* the contacts carry the load up to e ~ +6e-4, where a gap opens next to an end column.
# "contact": around each strip's own L*, on the contact branch (one slope: scenes/strain.toml's default);
# "tension": past the opening, where only the binding holds the strip (taigran.report's second window);
# "lattice": the paper's reading, strains from the touching lattice L0, whose s = 0 lies on the kink.
WINDOWS: dict[str, tuple[str, list[float]]] = {
    "contact": ("rest", [-1e-4, -5e-5, 0.0, 5e-5]),
    "tension": ("rest", [1e-3, 1.2e-3, 1.4e-3]),
    "lattice": ("lattice", [-5e-4, -4e-4, -3e-4, -2e-4, -1e-4, 0.0]),
}


@dataclass
class StrainProtocol(ProtocolSection):
    kind: str = "strain"
    # A tangential law settles by MD or the paper's fixed time (FIRE does not move the angles); the rest stage
    # settles the model without it (protocols.rest).
    FRICTION: typing.ClassVar[bool] = True
    strains: list[float] = field(default_factory=lambda: [-1e-4, -5e-5, 0.0, 5e-5, 1e-4])
    settle: str = "md"  # md | fire | paper
    ends: str = "hold_x"  # hold_x | clamp
    end_angles: str = "free"  # free | held: whether the end columns' grains turn (with a tangential law)
    start: str = "affine"  # affine | move_end
    # A start perturbed by this many diameters: every grain not held moves off its strained lattice site by
    # perturb x D times a standard normal draw per coordinate (seeded by assembly.seed and the system's place
    # in the batch). 0: the lattice itself. The reproduction's verdict asks which readings survive 1e-9.
    perturb: float = 0.0
    t_final: float = 2000.0  # cap on the settle time (md) / fixed time (paper)
    t_paper: float = 50.0
    paper_dt: float = 1e-3  # the paper's step: the paper mode runs t = 0..t_paper at this dt, whatever integrator.dt
    force_tol: float = 1e-7
    kinetic_tol: float = 1e-14
    check_every: int = 100
    chunk_steps: int = 20000
    steps: int = 0  # > 0: exactly this many steps, no settling (throughput runs)
    # The MD settle's energy check (engine.SettleCriteria.energy_rise): a system whose energy rises above
    # its lowest by more than this fraction of its scale has diverged. Unset: 1000 machine epsilons of
    # the precision (at least 1e-8 with a tangential law: engine.systems.ROTATING_ENERGY_RISE); a number >= 0;
    # "off" drops the check.
    energy_rise: float | str | None = None
    # Written by the loader, not by hand: the tolerances that backend.precision = "f32" raised, and
    # from what (e.g. {force_tol = 1e-7, kinetic_tol = 1e-14}). It travels with the scene into
    # results.json, so a resumed run (whose scene comes from there) still says that they were raised.
    tolerances_raised_from: dict[str, float] = field(default_factory=dict)
    # What the strains are relative to: "lattice" (L = L0 (1 + s), L0 the touching lattice) or "rest"
    # (L = L*_v (1 + e), L*_v each variant's own rest length: the end columns' x distance when the strip
    # settles with nothing held, taigran.protocols.rest). With "rest" the same list is the same relative
    # strain from each system's own unloaded state; results.json records L* per fit.
    strain_origin: str = "lattice"
    # A fit's window crosses a kink when the contact count changes across it or the slope dF/dL between
    # consecutive lengths changes by more than this fraction (taigran.analysis.window_regime).
    kink_tol: float = 0.1
    # How strain_origin = "rest" finds L*: "free" (the free-ended FIRE settle; its end columns may settle
    # with their grains at slightly different x, so a held strip at L* keeps a small F, ~1e-5 of L0 in
    # strain on the 15-grain strip) or "root" (that refined to the root of the held strip's F(L)).
    rest_method: str = "free"
    # A named window (WINDOWS: contact, tension, lattice) sets strain_origin and strains, in place of theirs;
    # empty: strain_origin and strains as given.
    window: str = ""

    def validate(self, src):
        if self.window:
            choice(self, "window", tuple(WINDOWS), src)
            origin, strains = WINDOWS[self.window]
            self.strain_origin, self.strains = origin, list(strains)
        at_least(self, "steps", 0, src)
        choice(self, "strain_origin", ("lattice", "rest"), src)
        choice(self, "rest_method", ("free", "root"), src)
        if not (isinstance(self.kink_tol, (int, float)) and math.isfinite(self.kink_tol) and self.kink_tol > 0):
            raise InputError("protocol.kink_tol", self.kink_tol, "a relative slope change > 0", src)
        if not self.strains:
            raise InputError("protocol.strains", self.strains, "a non-empty list of strains > -1", src)
        for s in self.strains:
            if not math.isfinite(s) or s <= -1:
                raise InputError("protocol.strains", self.strains, "strains that are finite and > -1", src)
        if len(set(self.strains)) < 2:
            raise InputError("protocol.strains", self.strains, "at least two distinct strains to fit a modulus", src)
        choice(self, "settle", ("md", "fire", "paper"), src)
        choice(self, "ends", ("hold_x", "clamp"), src)
        choice(self, "end_angles", ("free", "held"), src)
        choice(self, "start", ("affine", "move_end"), src)
        if not (isinstance(self.perturb, (int, float)) and 0 <= self.perturb <= MAX_PERTURB):
            raise InputError("protocol.perturb", self.perturb, f"a displacement from 0 to {MAX_PERTURB:g} diameters",
                             src)  # fmt: skip
        for name in ("t_final", "t_paper", "paper_dt", "force_tol", "kinetic_tol"):
            positive(self, name, src)
        at_least(self, "check_every", 1, src)
        at_least(self, "chunk_steps", 1, src)
        at_most(self, "check_every", MAX_I32, src)
        at_most(self, "chunk_steps", MAX_I32, src)
        for name, value in self.tolerances_raised_from.items():
            if name not in F64_TOLS or not value > 0:
                raise InputError(
                    f"protocol.tolerances_raised_from.{name}",
                    value,
                    f"a tolerance > 0 under one of the names {', '.join(F64_TOLS)} (the loader writes this table)",
                    src,
                )
        rise = self.energy_rise
        if not (rise is None or rise == "off" or (isinstance(rise, float) and rise >= 0)):
            raise InputError(
                "protocol.energy_rise",
                rise,
                "unset (1000 machine epsilons of the precision), a number >= 0 (a fraction of the energy scale) "
                'or "off"',
                src,
            )

    def settle_energy_rise(self) -> float | None:
        """``energy_rise`` as SettleCriteria takes it: None (the default), a number, inf (off)."""
        return math.inf if self.energy_rise == "off" else self.energy_rise

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        """One system per configuration x strain (settle.strain_systems)."""
        n = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter).n
        return variant_count(scene.assembly) * len(self.strains), n

    def stages(self, scene: Scene) -> list:
        _, specs = strain_systems(scene)
        return settle_stages(scene, self.kind, len(specs), specs[0].n, [self.settle], len(default_variants(scene)))

    def sweep_points(self, scene: Scene) -> list[tuple[dict, dict]] | None:
        """One point per configuration (always in assembly.config, so equal scenes hash equal); a random
        placement (assembly.concentration) is one point."""
        if scene.assembly.concentration is not None:
            return None
        return one_config_points(scene.to_dict(), [v.config for v in default_variants(scene)])

    @staticmethod
    def batch_config(scene: dict) -> str | None:
        """Points of one named configuration each share a batch; a random placement runs alone."""
        asm = scene["assembly"]
        if asm["concentration"] is not None:
            return None
        named = asm["configs"] or ([asm["config"]] if asm["config"] else [])
        return named[0] if len(named) == 1 else None

    def validate_scene(self, scene: Scene) -> None:
        """Step counts over the time steps, the paper mode's dt, and the bitstrings against the lattice."""
        dt, src = scene.integrator.dt, scene.source
        counts = (("t_final", "integrator.dt", dt), ("t_paper", "protocol.paper_dt", self.paper_dt))
        for name, step_name, step in counts:
            if getattr(self, name) / step > MAX_STEPS:
                raise InputError(
                    step_name,
                    step,
                    f"a step that needs at most {MAX_STEPS:.3g} steps over protocol.{name} = "
                    f"{getattr(self, name):g} (lower protocol.{name} or raise dt)",
                    src,
                )
        m = scene.model
        timestep.check([timestep.case(self.paper_dt, m)], scene.integrator.scheme, scene.integrator.dt_check,
                       "protocol.paper_dt", src, warn=False)  # fmt: skip
        if self.end_angles == "held" and not m.rotates:
            raise InputError("protocol.end_angles", "held", '"free" without a tangential law (model.tangential): '
                             "the grains do not turn", src)  # fmt: skip
        if m.rotates and self.settle == "fire":
            raise InputError("protocol.settle", "fire", '"md" or "paper" with a tangential law (model.tangential): '
                             "FIRE does not move the angles", src)  # fmt: skip
        self.fit_tolerances_to_precision(scene)
        self.validate_assembly(scene)
        grains = scene.assembly.columns * scene.assembly.rows
        if self.strain_origin == "rest" and grains > CONTACT_COUNT_MAX_N:  # refused now, not after the settle
            raise InputError(
                "protocol.strain_origin",
                "rest",
                f"a strip of at most {CONTACT_COUNT_MAX_N} grains to measure its rest length (this one has {grains}); "
                'or protocol.strain_origin = "lattice" (or protocol.window = "lattice")',
                src,
            )

    def _f32_least(self, name: str) -> float:
        """The smallest tolerance float32 meets in this settle mode."""
        return F32_FIRE_FORCE_TOL if name == "force_tol" and self.settle == "fire" else F32_TOLS[name]

    def _floor_mode(self) -> str:
        return "fire" if self.settle == "fire" else "md"

    def fit_tolerances_to_precision(self, scene: Scene) -> None:
        """Settle tolerances float32 can meet: the defaults raised to F32_TOLS (FIRE: F32_FIRE_FORCE_TOL),
        other values below them refused.

        A tolerance equal to its default (F64_TOLS, the scene file's too) is raised, and the raise is
        written in ``tolerances_raised_from`` (so in the scene results.json holds, with the raised value):
        ``settle_tolerances`` and a note in results.json say so, in a resumed run too. An entry whose
        tolerance is still the raised one goes back to the value it was raised from under f64 (which meets
        it); one whose tolerance was changed since is dropped. A tolerance set to anything else below
        F32_TOLS is refused: it would never be met.
        """
        f32 = scene.backend.precision == "f32"
        raised = dict(self.tolerances_raised_from)
        for name, default in F64_TOLS.items():
            least = self._f32_least(name)
            value = getattr(self, name)
            if name in raised:
                if value == least and f32:
                    continue
                if value == least:  # f64 meets the tolerance the raise came from
                    setattr(self, name, raised.pop(name))
                    continue
                del raised[name]  # set to something else since: the record no longer describes it
            if not f32 or self.steps > 0 or value >= least:
                continue
            if value == default:
                setattr(self, name, least)
                raised[name] = value
                continue
            raise InputError(
                f"protocol.{name}",
                value,
                f"a tolerance >= {least:g} with backend.precision = f32: float32 round-off keeps "
                f"{F32_FLOORS[self._floor_mode()][name]} (measured on the strain scene), so a smaller one is never "
                f"met and the run would end at the step cap; {least:g} is the smallest that settles reliably "
                "(or use backend.precision = f64)",
                scene.source,
            )
        self.tolerances_raised_from = raised

    def settle_tolerances(self, precision: str) -> dict:
        """The tolerances the run settles to, and why, for results.json."""
        out = {"force_tol": self.force_tol, "kinetic_tol": self.kinetic_tol, "precision": precision}
        raised = self.tolerances_raised_from
        if raised:
            was = ", ".join(f"{k} {v:g}" for k, v in raised.items())
            now = ", ".join(f"{k} {getattr(self, k):g}" for k in raised)
            floors = " and ".join(F32_FLOORS[self._floor_mode()][k] for k in raised)
            out["note"] = (
                f"f32: the default settle tolerances ({was}) were raised to {now}, the smallest float32 meets: "
                f"its round-off keeps {floors} on the strain scene"
            )
        return out

    def validate_assembly(self, scene: Scene) -> None:
        """The configurations the scene names, each a bitstring that fits the lattice."""
        asm = scene.assembly
        if asm.concentration is not None or (not asm.configs and not asm.config):
            return
        named = [(f"assembly.configs[{k}]", c) for k, c in enumerate(asm.configs)] or [("assembly.config", asm.config)]
        check_configs(scene, named)


def check_configs(scene: Scene, named: list[tuple[str, str]]) -> None:
    """Each named bitstring parses against the scene's lattice (before any work)."""
    if not named:
        return
    lattice = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter)
    for field_name, text in named:
        try:
            parse_config(text, lattice, field_name)
        except InputError as exc:
            raise InputError(exc.field, exc.value, exc.valid, scene.source) from None


@dataclass
class StrainResult:
    """Per system (one per configuration x strain) and one fit per configuration.

    Top-level ``Y1``, ``slope``, ``intercept``, ``r2``, ``config`` and ``C`` are those
    of the first configuration; ``fits`` has them all. F is the tension
    (F_left - F_right) / 2, positive when the strip pulls its end columns inwards.
    """

    strain: list[float]
    L: list[float]
    F: list[float]
    F_left: list[float]
    F_right: list[float]
    settled: list[bool]
    settle_time: list[float | None]
    settle_steps: list[int]
    residual: list[float]
    kinetic: list[float]
    system_config: list[str]
    status: list[str]
    fits: list[dict]
    settle_mode: str
    L0: float
    A0: float
    Y1: float | None = None
    slope: float = float("nan")
    intercept: float = float("nan")
    r2: float = float("nan")
    config: str = ""
    C: float = float("nan")
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    complete: bool = True  # False in the partial results of an interrupted run
    n_grains: int = 0
    steps: int = 0
    engine: str = ""
    layout: str = ""  # the engine's plan.label: the loop layout and kernel that ran
    grain_steps_per_s: float = 0.0
    bytes_per_grain: float | None = None
    memory_per_grain: dict | None = None  # bytes per grain by part: state, step, neighbour_list, cell_list
    truncation: dict | None = None  # what a binding cutoff leaves out (None: every pair binds)
    dt: float = 0.0  # the step the settle mode ran at
    omega_dt: float = 0.0  # dt against the contact's time scale (taigran.physics.timestep)
    settle_tolerances: dict = field(default_factory=dict)  # force_tol, kinetic_tol, precision (and a note if raised)
    # "lattice": strain = L / L0 - 1; "rest": strain = L / L*_v - 1, L* per fit (fits[k]["L_star"]).
    strain_origin: str = "lattice"
    conventions: str = (
        "F is the tension (F_left - F_right) / 2, positive when the strip pulls its end columns inwards; Y1 is "
        "Eq. 15 on it (positive where the tension grows with L). Y1_right is Eq. 15 on F_right alone, the "
        "x-force the rest of the strip exerts on the right end column (negative under tension): at "
        "equilibrium F_right = -F, so Y1_right = -Y1, positive where the tension falls as L grows (the gap "
        "branch beyond the kink)."
    )

    def part_for(self, config: str, notes: list[str]) -> StrainResult:
        """The systems and the fit of one configuration of the batch, with ``notes`` (a sweep's merged batch
        split into its points)."""
        systems = [k for k, c in enumerate(self.system_config) if c == config]
        n = len(self.system_config)
        changes = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name not in ("fits", "notes") and isinstance(value, list) and len(value) == n:
                changes[f.name] = [value[k] for k in systems]  # the per-system lists
        fit = next(f for f in self.fits if f["config"] == config)
        changes.update({k: fit[k] for k in ("Y1", "slope", "intercept", "r2", "config", "C")})
        return dataclasses.replace(self, fits=[fit], notes=notes, **changes)

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        if len(self.L) > 60:  # a large batch: the fits only
            return "\n".join(self._fit_lines() + self.notes + [self.measured()])

        def num(v, spec):
            return format(v, spec) if v is not None and v == v else "-"

        lines = [
            f"{'config':<22}{'strain':>11}{'L':>12}{'F (tension)':>15}{'F_left':>13}{'F_right':>13}"
            f"{'settled':>9}{'residual':>11}"
        ]
        for k in range(len(self.L)):
            cfg = self.system_config[k]
            cfg = cfg if len(cfg) <= 21 else cfg[:18] + "..."
            lines.append(
                f"{cfg:<22}{self.strain[k]:>11.3g}{self.L[k]:>12.7f}{num(self.F[k], '.7e'):>15}"
                f"{num(self.F_left[k], '.5e'):>13}{num(self.F_right[k], '.5e'):>13}"
                f"{'yes' if self.settled[k] else 'NO':>9}{num(self.residual[k], '.2e'):>11}"
            )
        return "\n".join(lines + self._fit_lines() + self.notes + [self.measured()])

    def measured(self) -> str:
        """One line: what the run measured, from what lengths, relative to what."""
        strains = sorted(set(self.strain))
        span = f"{strains[0]:g} .. {strains[-1]:g}" if len(strains) > 1 else f"{strains[0]:g}"
        origin = ("each strip's own rest length L* (protocol.strain_origin = rest)" if self.strain_origin == "rest"
                  else f"the touching lattice L0 = {self.L0:.7g} (protocol.strain_origin = lattice)")  # fmt: skip
        if len(self.fits) == 1:
            f = self.fits[0]
            if f["Y1"] is None:
                return f"measured: no Y1 (F does not change over the {len(strains)} strains {span} from {origin})"
            regime = f.get("regime", "not checked")
            return (f"measured: Y1 = {f['Y1']:.6g} (Eq. 15) from F at {f['n_points']} settled lengths, strains "
                    f"{span} from {origin}; regime: {regime}")  # fmt: skip
        return (f"measured: Y1 (Eq. 15) of {len(self.fits)} configurations (above), each from F at {len(strains)} "
                f"lengths, strains {span} from {origin}")  # fmt: skip

    def write(self, out_dir: Path, scene: Scene) -> None:
        """f_of_l.csv (one row per system) and, unless output.plot = false, f_of_l.png."""
        io.write_csv(
            out_dir / "f_of_l.csv",
            {
                "config": self.system_config,
                "strain": self.strain,
                "L": self.L,
                "F": self.F,
                "F_left": self.F_left,
                "F_right": self.F_right,
                "settled": self.settled,
                "settle_time": self.settle_time,
                "residual": self.residual,
            },
        )
        if scene.output.plot:
            from ..plots import plot_f_of_l

            plot_f_of_l(self, out_dir / "f_of_l.png")

    def _fit_lines(self) -> list[str]:
        lines = []
        if self.n_grains > 15 and self.steps > 0:
            lines.append(f"{self.n_grains} grains per system, {self.engine}, {self.steps:,} steps, "
                         f"{self.grain_steps_per_s:.3g} grain-steps/s")  # fmt: skip
        for f in self.fits:
            y1 = "undefined (F constant)" if f["Y1"] is None else f"{f['Y1']:.6g}"
            iv = f.get("Y1_interval")
            if iv is not None and not f["determined"]:
                y1 = "undetermined [{:.4g}, {:.4g}]".format(*iv["interval_95"])
            elif iv is not None:
                y1 += " (time-averaged F: {:.6g}, 95% [{:.4g}, {:.4g}])".format(iv["Y1"], *iv["interval_95"])
            cfg = f["config"] if len(f["config"]) <= 40 else f"{f['config'][:37]}..."
            slope = "-" if f["slope"] is None else f"{f['slope']:.6g}"
            r2 = "-" if f["r2"] is None else f"{f['r2']:.6f}"
            line = f"{cfg}  C = {f['C']:.3f}  Y1 = {y1}  dF/dL = {slope}  R^2 = {r2}  [{self.settle_mode}]"
            if f.get("Y1_right") is not None:
                line += f"  Y1 (F_right) = {f['Y1_right']:.6g}"
            if "L_star" in f:
                line += f"  L* = {f['L_star']:.9g} (L*/L0 - 1 = {f['L_star_relative']:.4g})"
            if "regime" in f:
                line += f"  regime: {f['regime']}"
            lines.append(line)
        return lines


def strain(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> StrainResult:
    """Set L_k = L0 (1 + s_k) (or L*_v (1 + e_k), strain_origin = "rest"), settle every system of the batch,
    measure F_k, fit Y1 per configuration."""
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    start = time.perf_counter()
    resume = resume or {}
    meta = resume.get("meta") or {}
    rest = None
    if proto.strain_origin == "rest":
        rest, resume = _rest_stage(scene, observers, resume, meta)
    lattice, specs = strain_systems(scene, rest=None if rest is None else rest.L_star)
    try:
        m = settle_and_measure(scene, specs, proto.settle, observers, resume=resume.get("sim"))
    except interrupts.RunInterrupted as exc:
        if rest is not None:
            exc.state["meta"] = {"stage": "strain", "rest": asdict(rest)}
        exc.state["result"] = _strain_result(scene, lattice, specs, exc.state["partial"], start, rest)
        exc.state["result"].complete = False
        raise
    return _strain_result(scene, lattice, specs, m, start, rest)


def _rest_stage(scene: Scene, observers, resume: dict, meta: dict):
    """Each variant's rest length (taigran.protocols.rest), unless a resumed run measured it already.

    Returns the rest lengths (a RestLengths whose L_star is what strain_systems takes) and what is left
    of ``resume`` for the strain stage.
    """
    from .rest import RestLengths, rest_state

    if meta.get("stage") == "strain":
        r = meta["rest"]
        return RestLengths(**{k: (np.asarray(v) if isinstance(v, list) else v) for k, v in r.items()}), resume
    try:
        with interrupts.redone_on_resume():
            rest = rest_state(scene, None, observers)
    except interrupts.RunInterrupted as exc:  # the rest stage takes seconds: a resume runs it again
        exc.state["sim"] = None
        exc.state["meta"] = {"stage": "rest"}
        raise
    return rest, {}


def _strain_result(scene: Scene, lattice: Lattice, specs, m: Measured, start: float, rest=None) -> StrainResult:
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    fits = fit_variants(lattice, specs, m.F, A0, F_right=m.F_right, contacts=m.contacts, kink_tol=proto.kink_tol)
    if m.F_mean is not None:  # the paper mode: Y1 with its interval, from F's time series
        for fit, extra in zip(fits, paper_intervals(lattice, specs, m, A0), strict=True):
            fit.update(extra)
    if rest is not None:
        for k, fit in enumerate(fits):
            fit.update(
                L_star_relative=float(rest.relative[k]),
                rest_converged=bool(rest.converged[k]),
                rest_residual=float(rest.residual[k]),
                rest_contacts=None if rest.contacts is None else int(rest.contacts[k]),
                rest_end_spread=float(rest.end_spread[k]),
                rest_method=rest.method,
                **({} if rest.L_free is None else {"L_free": float(rest.L_free[k])}),
            )
    strains = [s.label["strain"] for s in specs]
    first = fits[0]
    result = StrainResult(
        strain=strains,
        L=system_lengths(lattice, specs).tolist(),
        strain_origin=proto.strain_origin,
        F=m.F.tolist(),
        F_left=m.F_left.tolist(),
        F_right=m.F_right.tolist(),
        settled=m.settled.tolist(),
        settle_time=m.settle_time,
        settle_steps=[int(s) for s in m.settle_steps],
        residual=m.residual.tolist(),
        kinetic=m.kinetic.tolist(),
        system_config=[s.label["config"] for s in specs],
        status=m.status,
        fits=fits,
        settle_mode=proto.settle,
        L0=lattice.L0,
        A0=A0,
        Y1=first["Y1"],
        slope=first["slope"],
        intercept=first["intercept"],
        r2=first["r2"],
        config=first["config"],
        C=first["C"],
        wall_s=time.perf_counter() - start,
        notes=unsettled_notes(m, proto, proto.settle),
        n_grains=lattice.n,
        steps=m.steps,
        engine=m.engine,
        layout=m.layout,
        grain_steps_per_s=m.grain_steps_per_s,
        bytes_per_grain=m.bytes_per_grain,
        memory_per_grain=m.memory_per_grain,
        truncation=truncation_of(scene, lattice),
        dt=(dt := mode_dt(scene, proto.settle)),
        omega_dt=omega_dt_of(scene, dt),
        settle_tolerances=proto.settle_tolerances(scene.backend.precision),
    )
    if "note" in result.settle_tolerances:
        result.notes.append(result.settle_tolerances["note"])
    result.notes += kink_notes(fits)
    result.notes += undetermined_notes(fits)
    if rest is not None and not rest.converged.all():
        why = f"free-ended settles did not meet force_tol {proto.force_tol:g}"
        if rest.method == "root":
            why = f"rest lengths were not pinned down ({why}, or the secant root of F(L) stalled or crossed a kink)"
        result.notes.append(f"rest length: {int((~rest.converged).sum())} of {rest.converged.size} {why}; "
                            "their L* is approximate")  # fmt: skip
    result.error = m.error
    return result


def undetermined_notes(fits: list[dict]) -> list[str]:
    """A note per paper-mode fit whose 95% interval of Y1 includes zero: its Eq. 15 Y1 is noise."""
    notes = []
    for f in fits:
        if f.get("determined") is False:
            iv = f["Y1_interval"]
            lo, hi = iv["interval_95"]
            y1 = "undefined" if f["Y1"] is None else f"{f['Y1']:.4g}"
            notes.append(
                f"{f['config']}: Y1 undetermined in the paper mode: {iv['reason']} (time-averaged F over the "
                f"last {PAPER_SAMPLE_FRACTION:.0%} of the run, batch-means errors; 95% interval [{lo:.4g}, {hi:.4g}]); "
                f"Eq. 15 on the final F (Y1 = {y1}) regresses L on noise"
            )
    return notes


def kink_notes(fits: list[dict]) -> list[str]:
    """A note per fit whose strain window crosses a regime change of F(L): its Y1 mixes two slopes."""
    return [
        f"{f['config']}: the strain window {f['regime']}; its Y1 mixes two branches of F(L)"
        for f in fits
        if f.get("crosses_kink")
    ]


PROTOCOL = ProtocolSpec("strain", StrainProtocol, strain)
