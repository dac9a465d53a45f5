"""The confined strain experiment: the strip between two flat walls, the top one servo-controlled to hold a confining
pressure, at several lengths L; Y1 by Eq. 15 at each pressure.

One system per (pressure, strain), pressures outer, all in one batch. Each starts as the strain experiment's
strip at L = L0 (1 + s) from the touching lattice (``protocol.strains``; its end columns held in x as
``protocol.ends`` says, the platens that set L), between a fixed wall touching its bottom row and a wall touching
its top row (``taigran.physics.wall``: the contact model's normal law and dashpot against a plane; walls are
smooth). The top wall is servo-controlled: every ``protocol.servo_every`` steps it takes the velocity

    v = -alpha (F_target - F_wall) / (k_r n_c T)

(+ is up), F_wall the force the grains' elastic contacts press on it (the dashpot's share left out: at rest it
is zero), F_target = P (L + D) the pressure P over the strip's extent
along the wall, n_c the grains touching it (at least one), T the interval's duration and alpha
``protocol.servo_gain``. Over one interval the wall then moves by alpha of the distance that would close the
error against its contacts' springs alone; the sample behind them is softer, so the error closes by at most alpha
an interval and the control does not overshoot for alpha <= 1 (the contact dashpot damps the sample's own ringing,
whose period should be shorter than T). MD runs until each system has settled (``protocol.force_tol``,
``protocol.kinetic_tol``) with its wall force within ``protocol.pressure_tol`` of F_target, capped at
``protocol.t_final``. Pressures are > 0: at P = 0 nothing holds the strip against a wall (its ends are free in y),
so it rattles between them; the unconfined strip is the strain experiment's.

A wall that cannot hold its pressure stops its system with the reason: the engine's runaway-overlap guard (the
pressure pushes grains half into each other or into a wall), or the walls within half a grain of each other (the
grains squeezed out from between them).
F = (F_left - F_right) / 2 on the end columns as in the strain experiment; Y1 (Eq. 15, A0 = 2.5 D^2) from F(L) at
each pressure. No rest-length stage: under pressure the strip's rest length moves, so the strains are the
lattice's (the default window lies about the free strip's rest length, -6.2e-4 of L0: on the contact branch).
"""

from __future__ import annotations

import math
import time
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import analysis, interrupts, io
from ..config import MAX_I32, ProtocolSection, Scene
from ..engine import CLAMP, HOLD_X, LEFT_END, NOT_END, RIGHT_END, SETTLED, SettleCriteria, SystemSpec
from ..engine.systems import OVERLAP, RUNNING, SYS
from ..engine.walls import summed
from ..errors import InputError
from ..lattice import Lattice, parse_config
from ..observers import Attached
from ..physics.wall import SIDES
from ..run import announce, drive
from ..validators import at_least, choice, positive
from .base import ProtocolSpec
from .pull import dash_or
from .settle import make_engine, strained_positions

TOP = SIDES.index("top")
# Why a system stopped before its wall held its pressure (results: ``stopped``).
CRUSHED = "the walls came within half a grain of each other: the grains do not hold this pressure apart"


@dataclass
class ConfinedProtocol(ProtocolSection):
    kind: str = "confined"
    FRICTION: typing.ClassVar[bool] = True  # MD turns the grains with a tangential law
    pressures: list[float] = field(default_factory=lambda: [1e-3, 3e-3, 1e-2, 3e-2])  # force per length on the wall
    strains: list[float] = field(default_factory=lambda: [-7.2e-4, -6.7e-4, -6.2e-4, -5.7e-4])  # L = L0 (1 + s)
    ends: str = "hold_x"  # hold_x | clamp
    servo_gain: float = 0.5  # alpha: the fraction of the wall's force error an interval closes at most
    servo_every: int = 25  # steps between the servo's updates (and the settle checks)
    pressure_tol: float = 1e-3  # |F_wall - F_target| within this fraction of F_target
    force_tol: float = 1e-7
    kinetic_tol: float = 1e-14
    t_final: float = 3000.0  # the cap on each system's MD time
    chunk_steps: int = 20000

    def validate(self, src):
        choice(self, "ends", ("hold_x", "clamp"), src)
        for name in ("force_tol", "kinetic_tol", "t_final", "pressure_tol"):
            positive(self, name, src)
        if not (isinstance(self.servo_gain, (int, float)) and 0 < self.servo_gain <= 1):
            raise InputError("protocol.servo_gain", self.servo_gain, "a number in (0, 1] (the servo then does not "
                             "overshoot)", src)  # fmt: skip
        for name in ("servo_every", "chunk_steps"):
            at_least(self, name, 1, src)
            if getattr(self, name) > MAX_I32:
                raise InputError(f"protocol.{name}", getattr(self, name), f"at most {MAX_I32}", src)
        p = self.pressures
        if not (isinstance(p, list) and p and all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0
                                                    for v in p)):  # fmt: skip
            # at P = 0 nothing holds the strip against a wall: free in y, it rattles between them and never settles
            raise InputError("protocol.pressures", p, "a list of finite pressures > 0 (force per unit length; the "
                             "unconfined strip is the strain scene's)", src)  # fmt: skip
        if len(set(p)) != len(p):
            raise InputError("protocol.pressures", p, "distinct pressures", src)
        s = self.strains
        if not (isinstance(s, list) and len(s) >= 2 and all(isinstance(v, (int, float)) and -0.5 < v < 0.5
                                                             for v in s)):  # fmt: skip
            raise InputError("protocol.strains", s, "at least two strains between -0.5 and 0.5 (Eq. 15 fits a "
                             "slope)", src)  # fmt: skip
        if len(set(s)) != len(s):
            raise InputError("protocol.strains", s, "distinct strains", src)

    def steps(self, scene: Scene) -> int:
        return int(math.ceil(self.t_final / scene.integrator.dt))

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        asm = scene.assembly
        return len(self.pressures) * len(self.strains), Lattice(asm.columns, asm.rows, scene.model.diameter).n

    def stages(self, scene: Scene) -> list:
        from ..estimate import Stage

        b, n = self.batch_shape(scene)
        return [Stage("confined (MD, servo wall)", b, n, self.steps(scene), scene.model.cutoff, bounded=True,
                      samples=self.steps(scene) // self.servo_every, walls=True)]  # fmt: skip

    def validate_scene(self, scene: Scene) -> None:
        if self.steps(scene) > MAX_I32:
            raise InputError("protocol.t_final", self.t_final, f"at most {MAX_I32} steps of integrator.dt",
                             scene.source)  # fmt: skip
        if scene.model.normal != "linear":
            raise InputError("model.normal", scene.model.normal, '"linear" in the confined experiment (its walls '
                             "take the linear law)", scene.source)  # fmt: skip
        if scene.integrator.events:
            raise InputError("integrator.events", True, "false in the confined experiment (the event-aware step has "
                             "no walls)", scene.source)  # fmt: skip
        if scene.assembly.configs:
            raise InputError("assembly.configs", scene.assembly.configs, "unset: the confined experiment takes one "
                             "configuration (assembly.config)", scene.source)  # fmt: skip
        lattice = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter)
        try:
            parse_config(scene.assembly.config, lattice)
        except InputError as exc:
            raise InputError(exc.field, exc.value, exc.valid, scene.source) from None


def confined_systems(scene: Scene) -> tuple[Lattice, list[SystemSpec], np.ndarray]:
    """One system per (pressure, strain), pressures outer, between a bottom and a top wall touching the strip's
    outer rows; and each one's target force on the top wall, P (L + D)."""
    proto: ConfinedProtocol = scene.protocol  # type: ignore[assignment]
    D = scene.model.diameter
    lattice = Lattice(scene.assembly.columns, scene.assembly.rows, D)
    types = parse_config(scene.assembly.config, lattice)
    ends = lattice.left | lattice.right
    hold = np.where(ends, CLAMP if proto.ends == "clamp" else HOLD_X, 0).astype(np.int32)
    end = np.where(lattice.left, LEFT_END, np.where(lattice.right, RIGHT_END, NOT_END)).astype(np.int32)
    specs, targets = [], []
    for P in proto.pressures:
        for s in proto.strains:
            x = strained_positions(lattice, float(s), "affine")
            L = lattice.L0 * (1.0 + s)
            walls = {"bottom": float(x[:, 1].min() - D / 2), "top": float(x[:, 1].max() + D / 2)}
            label = {"config": scene.assembly.config, "pressure": float(P), "strain": float(s), "L": float(L)}
            specs.append(SystemSpec(x, types, scene.model, hold=hold, end=end, label=label, walls=walls))
            targets.append(float(P) * (L + D))
    return lattice, specs, np.array(targets)


class Servo:
    """The top wall's control (the module docstring's law), an observer every ``every`` steps. It reads only the
    engine's state (the walls' elastic pushes, their positions, the statuses), so a resumed run takes the same
    decisions, and a second call at a step it has taken changes nothing (the dashpot's share of a wall's push, which
    depends on the wall's own velocity, is left out: at rest it is zero)."""

    def __init__(self, targets: np.ndarray, gain: float, every: int, k_r: float, dt: float, tol: float,
                 closest: float):  # fmt: skip
        self.targets, self.gain, self.every, self.k_r, self.dt = targets, gain, every, k_r, dt
        self.tol = tol * targets
        self.closest = closest  # walls nearer than this (half the smallest grain) have nothing between them

    def errors(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """Each system's elastic force error on the top wall and the grains touching it."""
        pushes = sim.wall_pushes(elastic=True)
        return self.targets - summed(pushes)[:, TOP], np.count_nonzero(pushes[:, :, TOP] > 0, axis=1)

    def met(self, walls: dict[str, np.ndarray]) -> np.ndarray:
        """Which systems' walls (``Engine.wall_positions``) have come within ``closest`` of each other."""
        return walls["top"] - walls["bottom"] < self.closest

    def at_target(self, sim) -> np.ndarray:
        return np.abs(self.errors(sim)[0]) <= self.tol

    def __call__(self, sim, progress=None) -> None:
        err, n_c = self.errors(sim)
        at = np.abs(err) <= self.tol
        status = sim.st.get_sys()[:, SYS["status"]]
        running = status == RUNNING
        settled = status == SETTLED
        v = -self.gain * err / (self.k_r * np.maximum(n_c, 1) * self.every * self.dt)
        v = np.where(running | (settled & ~at), v, 0.0)
        sim.move_walls({"top": v})
        if np.any(settled & ~at):
            sim.rearm(settled & ~at)
        walls = sim.wall_positions()
        crushed = running & self.met(walls)
        if crushed.any():
            sim.stop(crushed)


@dataclass
class ConfinedResult:
    """Per system (``systems``): pressure, strain, L, F, the top wall's force and target, whether it settled and
    held its pressure; per pressure (``moduli``): Y1 and the fit."""

    systems: list[dict]
    moduli: list[dict]
    L0: float
    A0: float
    servo: dict
    wall_s: float = 0.0
    complete: bool = True
    notes: list[str] = field(default_factory=list)
    conventions: str = (
        "L = L0 (1 + strain), the end columns' centres apart, from the touching lattice; pressure P = force on the top "
        "wall per unit length of the strip's extent L + D (target P (L + D)); F = (F_left - F_right) / 2, the "
        "tension (negative in compression); Y1 by Eq. 15 over each pressure's lengths, A0 = 2.5 D^2; walls smooth"
    )

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        num = dash_or
        lines = [f"{'pressure':>10}{'strain':>10}{'L':>12}{'F':>15}{'F_wall':>13}{'target':>13}  settled  held"]
        for sy in self.systems:
            lines.append(f"{sy['pressure']:>10g}{sy['strain']:>10g}{sy['L']:>12.7f}{num(sy['F'], '.7e'):>15}"
                         f"{num(sy['F_wall'], '.5e'):>13}{sy['F_target']:>13.5e}  {'yes' if sy['settled'] else 'no':>7}"
                         f"  {'yes' if sy['held'] else 'no'}")  # fmt: skip
        for m in self.moduli:
            lines.append(f"P = {m['pressure']:g}: Y1 = {num(m['Y1'], '.5f')}  dF/dL = {num(m['slope'], '.5f')}  "
                         f"R^2 = {num(m['r2'], '.6f')}" + (f"  ({m['why']})" if m["why"] else ""))  # fmt: skip
        return "\n".join(lines + self.notes)

    def write(self, out_dir: Path, scene: Scene) -> None:
        """confined.csv (a row a system) and, unless output.plot = false, confined.png (Y1 against P)."""
        keys = ("pressure", "strain", "L", "F", "F_wall", "F_target", "wall_top", "settled", "held", "steps")
        io.write_csv(out_dir / "confined.csv", {k: [sy[k] for sy in self.systems] for k in keys})
        if scene.output.plot:
            plot_confined(self, out_dir / "confined.png")


def plot_confined(result: ConfinedResult, path) -> None:
    """F against L at each pressure, and Y1 against the pressure."""
    from ..plots import plt, save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    for k, m in enumerate(result.moduli):
        rows = [sy for sy in result.systems if sy["pressure"] == m["pressure"] and sy["F"] is not None]
        a.plot([sy["L"] for sy in rows], [sy["F"] for sy in rows], "o-", color=f"C{k % 10}", lw=0.8,
               label=f"P = {m['pressure']:g}")  # fmt: skip
    a.set_xlabel("L")
    a.set_ylabel("F (tension on the end columns)")
    a.set_title("confined: F(L) at each pressure")
    a.legend(fontsize=7)
    fitted = [m for m in result.moduli if m["Y1"] is not None]
    b.plot([m["pressure"] for m in fitted], [m["Y1"] for m in fitted], "o-")
    b.set_xlabel("confining pressure P (force per length)")
    b.set_ylabel("Y1 (Eq. 15)")
    b.set_title("Y1 against the confining pressure")
    fig.tight_layout()
    save_figure(fig, path)


def confined(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> ConfinedResult:
    """Confine each system at its pressure, hold it at its length, settle, measure (module docstring)."""
    proto: ConfinedProtocol = scene.protocol  # type: ignore[assignment]
    start = time.perf_counter()
    resume = resume or {}
    lattice, specs, targets = confined_systems(scene)
    dt = scene.integrator.dt
    if observers:
        announce(observers, "confined (MD, servo wall)", len(specs), "step")
    sim = make_engine(scene, specs, dt, energy_guard=None)  # the servo wall does work
    closest = 0.5 * min(float(sp.grain_diameters().min()) for sp in specs)
    servo = Servo(targets, proto.servo_gain, proto.servo_every, scene.model.k_r, dt, proto.pressure_tol, closest)
    if resume.get("sim") is not None:
        sim.restore(resume["sim"])
    else:
        servo(sim)  # the walls' first velocities, towards the grains
    settle = SettleCriteria(proto.force_tol, proto.kinetic_tol, proto.servo_every, energy_rise=math.inf)
    try:
        drive(sim, proto.steps(scene), settle, [*(observers or []), Attached(servo, proto.servo_every)],
              proto.chunk_steps, "confined (MD, servo wall)", raise_on_diverge=False)  # fmt: skip
    except interrupts.RunInterrupted as exc:
        # A stop (not a periodic checkpoint) comes before the chunk's observers: where the servo was due, its update
        # goes into the checkpoint, as an uninterrupted run takes it (where it was taken already, it changes nothing)
        if not isinstance(exc, interrupts.CheckpointDue) and exc.state.get("sim") is not None:
            if int(sim.steps.max()) % proto.servo_every == 0:
                servo(sim)
                exc.state["sim"] = sim.checkpoint()
        exc.state["meta"] = {"stage": "confined"}
        raise
    return _result(scene, lattice, specs, sim, servo, start)


def _result(scene: Scene, lattice: Lattice, specs, sim, servo: Servo, start: float) -> ConfinedResult:
    proto: ConfinedProtocol = scene.protocol  # type: ignore[assignment]
    d = sim.diagnostics()
    err, _ = servo.errors(sim)
    walls = sim.wall_positions()
    F_wall = servo.targets - err
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    systems, notes = [], []
    crushed = servo.met(walls)
    for b, sp in enumerate(specs):
        status = d.status[b]
        diverged = status == "diverged"
        held = bool(abs(err[b]) <= servo.tol[b]) and not diverged
        sy = {**sp.label, "F": None if diverged else float((d.f_left[b] - d.f_right[b]) / 2),
              "F_wall": None if diverged else float(F_wall[b]), "F_target": float(servo.targets[b]),
              "wall_top": float(walls["top"][b]), "wall_bottom": float(walls["bottom"][b]),
              "settled": status == "settled", "held": held, "status": status, "steps": int(d.steps[b]),
              "residual": float(d.residual[b]), "stopped": None}  # fmt: skip
        if diverged:
            why = int(sim.st.get_sys()[b, SYS["fail_reason"]])
            pushed = "diverged: an overlap passed the engine's limit, the pressure pushes grains into each other"
            sy["stopped"] = pushed if why == OVERLAP else "diverged"
        elif crushed[b]:
            sy["stopped"] = CRUSHED
        elif not (sy["settled"] and held):
            sy["stopped"] = (f"not settled with the wall at its force by t_final = {proto.t_final:g} (F_wall "
                             f"{F_wall[b]:.4g}, target {servo.targets[b]:.4g})")  # fmt: skip
        if sy["stopped"]:
            notes.append(f"P = {sy['pressure']:g}, strain {sy['strain']:g}: {sy['stopped']}")
        systems.append(sy)
    moduli = []
    for P in proto.pressures:
        rows = [sy for sy in systems if sy["pressure"] == P]
        good = [sy for sy in rows if sy["settled"] and sy["held"]]
        m = {"pressure": float(P), "Y1": None, "slope": None, "r2": None, "points": len(good), "why": None}
        if len(good) >= 2:
            fit = analysis.fit_modulus([sy["L"] for sy in good], [sy["F"] for sy in good], lattice.L0, A0)
            m.update(Y1=None if fit.Y1 is None else float(fit.Y1), slope=float(fit.slope), r2=float(fit.r2))
        else:
            m["why"] = "fewer than two lengths settled with the wall at its force"
        if len(good) < len(rows) and len(good) >= 2:
            m["why"] = f"from {len(good)} of {len(rows)} lengths"
        moduli.append(m)
    servo_info = {"gain": proto.servo_gain, "every": proto.servo_every, "pressure_tol": proto.pressure_tol,
                  "law": "v = -gain (F_target - F_wall) / (k_r n_c servo_every dt), + up"}  # fmt: skip
    return ConfinedResult(systems=systems, moduli=moduli, L0=lattice.L0, A0=A0, servo=servo_info,
                          wall_s=time.perf_counter() - start, notes=notes)  # fmt: skip


PROTOCOL = ProtocolSpec("confined", ConfinedProtocol, confined)
