"""Two grains collide: head-on, the restitution and contact time against the contact law's closed form (the
linear spring-dashpot's; Hertz's without damping), where it has one; at an angle (``protocol.angle``), the
velocities after in the lab frame and in the frame of the first touch."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..config import MAX_STEPS, ProtocolSection, Scene
from ..engine import SystemSpec, make_engine
from ..errors import InputError
from ..model import A, Model, contact_time
from ..observers import Attached
from ..physics.contact.normal import CollisionAnalytic
from ..run import announce, drive
from ..validators import at_least, at_most, positive
from .base import ProtocolSpec


@dataclass
class CollideProtocol(ProtocolSection):
    kind: str = "collide"
    speed: float = 1.0  # relative approach speed
    gap: float = 0.05  # distance closed before first touch, in units of D (head-on: the initial surface gap)
    phases: int = 8  # contact-onset phases averaged over, one system each
    t_final: float = 1000.0  # the longest run allowed: the grains must meet and separate within it
    angle: float = 0.0  # degrees between the relative velocity and the line of centres at first touch
    FRICTION = True  # a tangential law turns the grains: the run reports their angular velocities after

    def validate(self, src):
        if not 0.0 <= self.angle < 90.0:
            raise InputError("protocol.angle", self.angle, "degrees from 0 (head-on) to below 90 (a graze)", src)
        positive(self, "speed", src)
        positive(self, "gap", src)
        positive(self, "t_final", src)
        at_least(self, "phases", 1, src)
        at_most(self, "phases", 100_000, src)

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        """One two-grain system per contact-onset phase."""
        return self.phases, 2

    def stages(self, scene: Scene) -> list:
        from ..estimate import Stage

        return [Stage("collide", self.phases, 2, math.ceil(run_time(scene) / scene.integrator.dt), None)]

    def validate_scene(self, scene: Scene) -> None:
        m, src = scene.model, scene.source
        if m.k1 != 0:
            raise InputError("model.k1", m.k1, "0 for the collide scene: restitution is defined for contact alone", src)
        _, t_c = expected(m, self.speed)
        if not math.isfinite(t_c):
            raise InputError("model.k_v", m.k_v, "below critical damping, 2 sqrt(k_r m_eff), for a collision", src)
        # Refused before any work: a gap the grains take ages to close would run unbounded.
        needed = run_time(scene)
        if not needed <= self.t_final:
            raise InputError(
                "protocol.gap",
                self.gap,
                f"a gap the grains close and part again within protocol.t_final = {self.t_final:g}: at "
                f"protocol.speed = {self.speed:g} they meet at t = {self.gap / self.speed:.4g} and separate "
                f"at t = {needed:.4g} (raise protocol.t_final or speed, or lower the gap"
                + (", or the angle: a graze lasts as 1 / cos(angle))" if self.angle else ")"),
                src,
            )
        if self.t_final / scene.integrator.dt > MAX_STEPS:
            raise InputError(
                "integrator.dt",
                scene.integrator.dt,
                f"a step that needs at most {MAX_STEPS:.3g} steps over protocol.t_final = {self.t_final:g}",
                src,
            )


def onset_gaps(scene: Scene) -> np.ndarray:
    """The initial surface gap of each system: the contact onsets fall a fraction of a step apart."""
    proto: CollideProtocol = scene.protocol  # type: ignore[assignment]
    return proto.gap + np.arange(proto.phases) / proto.phases * proto.speed * scene.integrator.dt


def expected(model: Model, speed: float) -> tuple[CollisionAnalytic | None, float]:
    """The collision's closed form where the contact law has one (``Model.head_on``), and the contact time
    the run allows for: the closed form's, else the undamped law's, else the contact's time scale."""
    exact = model.head_on(speed)
    if exact is not None:
        return exact, exact.contact_time
    undamped = replace(model, k_v=0.0).head_on(speed)
    return None, undamped.contact_time if undamped is not None else contact_time(model)


def normal_speed(proto: CollideProtocol) -> float:
    """The approach speed along the line of centres at first touch: the speed, cos(angle) of it."""
    return proto.speed * math.cos(math.radians(proto.angle))


def run_time(scene: Scene) -> float:
    """How long the collide run lasts: the last system meets, stays in contact 1.5 contact times
    (it lasts one at the normal approach speed), then separates by 0.05 D at that speed."""
    proto: CollideProtocol = scene.protocol  # type: ignore[assignment]
    m = scene.model
    v_n = normal_speed(proto)
    _, t_c = expected(m, v_n)
    return float(onset_gaps(scene).max() / proto.speed + 1.5 * t_c + 0.05 * m.diameter / v_n)


def first_touch_frame(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The unit normal (from grain 0 to grain 1) and tangent at first touch: grain 1 approaches from +x along
    -x, offset by D sin(angle) in y."""
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])


def collision_specs(scene: Scene) -> list[SystemSpec]:
    """One two-grain system per onset phase: grain 0 moving +x and grain 1 -x at half the speed each, grain 1
    offset by D sin(angle) in y, so that after ``gap / speed`` they touch with the line of centres at ``angle``
    to their relative velocity (head-on: on the x axis, ``gap`` apart)."""
    proto: CollideProtocol = scene.protocol  # type: ignore[assignment]
    model: Model = scene.model
    D, v = model.diameter, proto.speed
    n, _ = first_touch_frame(proto.angle)
    specs = []
    for g in onset_gaps(scene):
        x = np.array([[-(D * n[0] + g) / 2, 0.0 - D * n[1] / 2], [(D * n[0] + g) / 2, D * n[1] / 2]])
        specs.append(SystemSpec(x, np.array([A, A]), model, velocities=np.array([[v / 2, 0.0], [-v / 2, 0.0]])))
    return specs


@dataclass
class CollideResult:
    restitution: float
    restitution_analytic: float | None  # None: the contact law has no closed form for it
    contact_time: float
    contact_time_analytic: float | None
    restitution_each: list[float]
    contact_time_each: list[float]
    scheme: str
    dt: float
    phases: int
    angle: float = 0.0
    # The velocities after, averaged over the phases: each grain's [vx, vy] in the lab frame, and its
    # [normal, tangential] components in the frame of the first touch (normal from grain 0 to grain 1).
    v_after: list[list[float]] | None = None
    v_after_contact_frame: list[list[float]] | None = None
    # The contact points' relative tangential velocity after over before, with a minus sign (their centres'
    # where the grains do not turn); None head-on, where it is 0 / 0.
    restitution_tangential: float | None = None
    restitution_tangential_each: list[float] | None = None
    # Each grain's angular velocity after (counter-clockwise), averaged over the phases: zero without friction.
    omega_after: list[float] | None = None
    # With friction: whether the contact slid throughout, its tangential force at the Coulomb limit at every step
    # it touched (engine.Engine.sliding), in every phase and in each; None without friction.
    slid_throughout: bool | None = None
    slid_throughout_each: list[bool | None] | None = None  # None for a phase whose grains never touched
    # The energy, averaged over the phases: the total before the collision and after it, and the work the normal
    # dashpot and the tangential law dissipated (engine.Engine.dissipated, by term); ``energy_miss`` is after +
    # dissipated - before, the integrator's error (docs/contacts.md). The last two are None where nothing was
    # booked: the event-aware step, or a run resumed from a checkpoint written before collide booked it.
    energy_before: float | None = None
    energy_after: float | None = None
    dissipated: dict[str, float] | None = None
    energy_miss: float | None = None
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    def _sliding_line(self) -> str:
        each = self.slid_throughout_each
        if all(each):
            return "the contact slid throughout (its tangential force at the Coulomb limit at every step)\n"
        stuck = sum(1 for s in each if s is False)
        apart = f"; no contact in {each.count(None)}" if None in each else ""
        return f"the contact stuck for part of the time in {stuck} of {self.phases} phases{apart}\n"

    def _energy_line(self) -> str:
        if self.dissipated is None:
            return ""
        terms = f"{self.dissipated['normal_damping']:.7f} by the normal dashpot"
        if self.slid_throughout_each is not None:  # (friction)
            terms += f", {self.dissipated['tangential']:.7f} by the tangential law"
        return (
            f"energy {self.energy_before:.7f} before, {self.energy_after:.7f} after; dissipated {terms}; the "
            f"balance misses by {self.energy_miss:.1e}\n"
        )

    def summary(self) -> str:
        none = "no closed form for this contact law"
        e, t = self.restitution_analytic, self.contact_time_analytic
        e_vs = none if e is None else f"analytic {e:.7f}, error {self.restitution - e:+.2e}"
        t_vs = none if t is None else f"analytic {t:.7f}, relative error {self.contact_time / t - 1:+.2e}"
        if self.angle:
            (n0, t0), (n1, t1) = self.v_after_contact_frame
            (x0, y0), (x1, y1) = self.v_after
            return (
                f"at {self.angle:g} degrees: normal restitution e_n = {self.restitution:.7f}, tangential e_t = "
                f"{self.restitution_tangential:.7f} (first-touch frame; the line of centres turns while the grains "
                f"touch)\n"
                f"velocities after, lab frame (x, y): grain 0 ({x0:.7f}, {y0:.7f}), grain 1 ({x1:.7f}, {y1:.7f})\n"
                f"velocities after, first-touch frame (normal, tangential): grain 0 ({n0:.7f}, {t0:.7f}), grain 1 "
                f"({n1:.7f}, {t1:.7f})\n"
                + (
                    f"angular velocities after: grain 0 {self.omega_after[0]:.7f}, grain 1 {self.omega_after[1]:.7f}\n"
                    if any(self.omega_after or ())
                    else ""
                )
                + (self._sliding_line() if self.slid_throughout_each is not None else "")
                + self._energy_line()
                + f"contact time   = {self.contact_time:.7f}\n"
                f"{self.scheme}, dt = {self.dt:g}, averaged over {self.phases} contact-onset phases"
            )
        return (
            f"restitution  e = {self.restitution:.7f}  ({e_vs})\n"
            f"contact time   = {self.contact_time:.7f}  ({t_vs})\n"
            + self._energy_line()
            + f"{self.scheme}, dt = {self.dt:g}, averaged over {self.phases} contact-onset phases"
        )

    def write(self, out_dir: Path, scene: Scene) -> None:
        """Nothing beside results.json: every number is in it."""


def collide(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> CollideResult:
    """Two grains meet head-on; measure e and the contact time from the free flight before and after."""
    proto: CollideProtocol = scene.protocol  # type: ignore[assignment]
    model: Model = scene.model
    if model.k1 != 0:
        raise InputError(
            "model.k1",
            model.k1,
            "0 for the collide scene: restitution is defined for contact alone",
            scene.source,
        )
    dt = scene.integrator.dt
    exact, t_c = expected(model, normal_speed(proto))
    if not math.isfinite(t_c):
        raise InputError("model.k_v", model.k_v, "below critical damping (2 sqrt(k_r m_eff))", scene.source)
    D, v = model.diameter, proto.speed
    gaps = onset_gaps(scene)
    specs = collision_specs(scene)
    i = scene.integrator
    announce(observers, "collide", len(specs))
    # the layout engine.plan names (on a GPU the threads layout, which turns grains there too)
    # The energy ledger, but with the event-aware step (its sub-steps are not booked) and for a checkpoint that
    # has none (an interrupted run of a version before the ledger): no balance rather than a wrong one.
    saved = resume.get("sim") if resume else None
    ledger = not i.events and (saved is None or "ledger_work" in saved)
    sim = make_engine(specs, dt, scheme=i.scheme, dt_check=i.dt_check, events=i.events, record_sliding=True,
                      record_dissipation=ledger)  # fmt: skip
    if saved is not None:  # an interrupted collision, where it stopped
        sim.restore(saved)
    steps = int(math.ceil(run_time(scene) / dt))
    start = time.perf_counter()
    drive(sim, steps, None, observers, label="collide")
    x, vel = sim.positions(), sim.velocities()
    T = sim.diagnostics().time
    r = x[:, 1] - x[:, 0]  # from grain 0 to grain 1, after
    u = vel[:, 1] - vel[:, 0]  # grain 1's velocity relative to grain 0's, after
    dist = np.linalg.norm(r, axis=1)
    if np.any(dist <= D) or np.any((r * u).sum(axis=1) <= 0):
        raise InputError("protocol", "collide", "a run long enough for the grains to separate", scene.source)
    omega = sim.angular_velocities()
    sliding = sim.sliding()  # (touched, slid throughout) per phase; None without friction
    booked = sim.dissipated()  # per term, per phase; None with the event-aware step
    e_before, e_after = sim.initial_energy, sim.diagnostics().energy
    n, t = first_touch_frame(proto.angle)
    e = (u @ n) / normal_speed(proto)  # head-on: (v_1 - v_0)_x / speed, exactly
    # grain 1's contact point relative to grain 0's, along t: (v_1 - v_0).t - (R_0 omega_0 + R_1 omega_1)
    u_t = u @ t - 0.5 * D * (omega[:, 0] + omega[:, 1]) if model.rotates else u @ t
    e_t = -u_t / (v * math.sin(math.radians(proto.angle))) if proto.angle else None
    if proto.angle == 0.0:  # head-on, along x: the separation over the speed (the stored fixtures' bits)
        t_off = T - (r[:, 0] - D) / u[:, 0]
    else:  # apart, each pair moves on a straight line: back along it to where the centres were D apart
        uu, ru = (u * u).sum(axis=1), (r * u).sum(axis=1)
        c = dist * dist - D * D
        t_off = T - c / (ru + np.sqrt(ru * ru - uu * c))  # the later root, the parting (no cancellation)
    tc = t_off - gaps / v
    frame = np.stack([vel @ n, vel @ t], axis=-1)  # (phases, grain, [normal, tangential])
    return CollideResult(
        restitution=float(e.mean()),
        restitution_analytic=None if exact is None or proto.angle else exact.restitution,
        contact_time=float(tc.mean()),
        contact_time_analytic=None if exact is None or proto.angle else exact.contact_time,
        restitution_each=e.tolist(),
        contact_time_each=tc.tolist(),
        scheme=scene.integrator.scheme,
        dt=dt,
        phases=proto.phases,
        angle=proto.angle,
        v_after=vel.mean(axis=0).tolist(),
        v_after_contact_frame=frame.mean(axis=0).tolist(),
        restitution_tangential=None if e_t is None else float(e_t.mean()),
        restitution_tangential_each=None if e_t is None else e_t.tolist(),
        omega_after=omega.mean(axis=0).tolist(),
        slid_throughout=None if sliding is None else bool(sliding[1].all()),  # (slid implies touched)
        slid_throughout_each=None if sliding is None else _each_slid(*sliding),
        energy_before=float(e_before.mean()),
        energy_after=float(e_after.mean()),
        dissipated=None if booked is None else {k: float(v.mean()) for k, v in booked.items()},
        energy_miss=None if booked is None else float((e_after + sum(booked.values()) - e_before).mean()),
        wall_s=time.perf_counter() - start,
    )


def _each_slid(touched: np.ndarray, slid: np.ndarray) -> list[bool | None]:
    """Per phase: whether its contact slid throughout, None where its grains never touched."""
    return [bool(s) if t else None for t, s in zip(touched, slid, strict=True)]


PROTOCOL = ProtocolSpec("collide", CollideProtocol, collide)
