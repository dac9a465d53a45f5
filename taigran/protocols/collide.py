"""The head-on collision: restitution and contact time against the contact law's closed form (the linear
spring-dashpot's; Hertz's without damping), where it has one."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..config import MAX_STEPS, ProtocolSection, Scene
from ..engine import Simulation, SystemSpec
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
    gap: float = 0.05  # initial surface gap, in units of D
    phases: int = 8  # contact-onset phases averaged over, one system each
    t_final: float = 1000.0  # the longest run allowed: the grains must meet and separate within it

    def validate(self, src):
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
                f"at t = {needed:.4g} (raise protocol.t_final or speed, or lower the gap)",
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


def run_time(scene: Scene) -> float:
    """How long the collide run lasts: the last system meets, stays in contact 1.5 contact times
    (it lasts one), then separates by 0.05 D."""
    proto: CollideProtocol = scene.protocol  # type: ignore[assignment]
    m = scene.model
    _, t_c = expected(m, proto.speed)
    return float(onset_gaps(scene).max() / proto.speed + 1.5 * t_c + 0.05 * m.diameter / proto.speed)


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
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        none = "no closed form for this contact law"
        e, t = self.restitution_analytic, self.contact_time_analytic
        e_vs = none if e is None else f"analytic {e:.7f}, error {self.restitution - e:+.2e}"
        t_vs = none if t is None else f"analytic {t:.7f}, relative error {self.contact_time / t - 1:+.2e}"
        return (
            f"restitution  e = {self.restitution:.7f}  ({e_vs})\n"
            f"contact time   = {self.contact_time:.7f}  ({t_vs})\n"
            f"{self.scheme}, dt = {self.dt:g}, averaged over {self.phases} contact-onset phases"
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
    exact, t_c = expected(model, proto.speed)
    if not math.isfinite(t_c):
        raise InputError("model.k_v", model.k_v, "below critical damping (2 sqrt(k_r m_eff))", scene.source)
    D, v = model.diameter, proto.speed
    gaps = onset_gaps(scene)
    specs = []
    for g in gaps:
        x = np.array([[-(D + g) / 2, 0.0], [(D + g) / 2, 0.0]])
        specs.append(SystemSpec(x, np.array([A, A]), model, velocities=np.array([[v / 2, 0.0], [-v / 2, 0.0]])))
    i = scene.integrator
    announce(observers, "collide", len(specs))
    sim = Simulation(specs, dt=dt, scheme=i.scheme, dt_check=i.dt_check, events=i.events)
    if resume and resume.get("sim") is not None:  # an interrupted collision, where it stopped
        sim.restore(resume["sim"])
    steps = int(math.ceil(run_time(scene) / dt))
    start = time.perf_counter()
    drive(sim, steps, None, observers, label="collide")
    x, vel = sim.positions(), sim.velocities()
    T = sim.diagnostics().time
    sep = x[:, 1, 0] - x[:, 0, 0] - D
    v_out = vel[:, 1, 0] - vel[:, 0, 0]
    if np.any(sep <= 0) or np.any(v_out <= 0):
        raise InputError("protocol", "collide", "a run long enough for the grains to separate", scene.source)
    e = v_out / v
    t_on = gaps / v
    t_off = T - sep / v_out
    tc = t_off - t_on
    return CollideResult(
        restitution=float(e.mean()),
        restitution_analytic=None if exact is None else exact.restitution,
        contact_time=float(tc.mean()),
        contact_time_analytic=None if exact is None else exact.contact_time,
        restitution_each=e.tolist(),
        contact_time_each=tc.tolist(),
        scheme=scene.integrator.scheme,
        dt=dt,
        phases=proto.phases,
        wall_s=time.perf_counter() - start,
    )


PROTOCOL = ProtocolSpec("collide", CollideProtocol, collide)
