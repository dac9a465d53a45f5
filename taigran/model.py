"""Grain types and the force-law parameters of the model (MODEL.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .errors import InputError
from .physics.contact.damping import DAMPING_LAWS
from .physics.contact.normal import NORMAL_LAWS, CollisionAnalytic, linear_collision
from .physics.contact.tangential import (
    DEFAULT_INERTIA,
    FRICTION_VARIANTS,
    INERTIA,
    NO_ROLLING,
    NO_TANGENTIAL,
    ROLLING_FIELDS,
    ROLLING_LAWS,
    TANGENTIAL_LAWS,
    rolling_spring,
    turning_spring,
)

# Grain types; the integer codes index the k_ij table and the per-type b.
A, E, I = 0, 1, 2
TYPE_NAMES = ("A", "E", "I")
N_TYPES = len(TYPE_NAMES)  # the size of the k_ij table and of b; every loop and array reads it here


@dataclass(frozen=True)
class Model:
    """Parameters of the force laws. Defaults are the paper's values.

    ``k_EE = None`` means "like A" (k_EE = k1, MODEL.md open choice 6).
    """

    k1: float = 1e-2
    k2: float = 1e-5
    k_EE: float | None = None
    b: tuple[int, ...] = (1,) * N_TYPES  # b_i, one per grain type
    k_r: float = 50.0
    k_v: float = 0.5
    mass: float = 1.0
    diameter: float = 1.0
    cutoff: float | None = None  # binding range in units of D; None: every pair (the paper)
    normal: str = "linear"  # the normal elastic law, by name: "linear" (the paper's spring, F = k_r xi) or "hertz"
    youngs_modulus: float | None = None  # Hertz: the grains' E (with poisson_ratio); unset: F = k_r xi^(3/2)
    poisson_ratio: float | None = None  # Hertz: the grains' nu, from -1 to 0.5 (with youngs_modulus)
    # the normal damping law, by name: "constant" (the paper's dashpot, k_v dxi/dt; k_v = 0 compiles none)
    damping: str = "constant"
    # the tangential law, by name: "none" (the paper: no friction, the grains do not turn) or "linear_history"
    tangential: str = NO_TANGENTIAL
    k_t: float | None = None  # linear_history: the tangential spring's stiffness
    gamma_t: float | None = None  # linear_history: the tangential dashpot (unset: 0)
    mu: float | None = None  # linear_history: the Coulomb friction coefficient
    inertia: str | None = None  # with a tangential law: "disc" (m d^2 / 8, unset) or "sphere" (m d^2 / 10)
    # with a tangential law: "conserving" (unset) or "lammps" (LAMMPS's spin velocity; contact.tangential.spin_levers)
    friction_variant: str | None = None
    # rolling resistance, with a tangential law: "none" or "sds" (a spring-dashpot-slider on the rolling displacement)
    rolling: str = NO_ROLLING
    k_roll: float | None = None  # sds: the rolling spring's stiffness
    gamma_roll: float | None = None  # sds: the rolling dashpot (unset: 0)
    mu_roll: float | None = None  # sds: the rolling slider's limit, mu_roll |F_n|

    def __post_init__(self) -> None:
        validate_model(self)

    @property
    def k_ee(self) -> float:
        return self.k1 if self.k_EE is None else self.k_EE

    def k_table(self) -> np.ndarray:
        """The symmetric N_TYPES x N_TYPES table k_ij indexed by type (A, E, I)."""
        return k_table(self.k1, self.k2, self.k_ee)

    @property
    def has_binding(self) -> bool:
        return bool(np.any(self.k_table() != 0.0))

    @property
    def has_dashpot(self) -> bool:
        return self.k_v != 0.0

    @property
    def rotates(self) -> bool:
        """Whether the grains turn: a tangential law gives them torques."""
        return self.tangential != NO_TANGENTIAL

    def frictionless(self) -> Model:
        """This model without its tangential law and rolling resistance (itself where it has none): its static
        equilibria with no stored tangential displacement are the frictional model's too."""
        if not self.rotates:
            return self
        turning = {name for law in TANGENTIAL_LAWS.values() for name in law.fields} | set(ROLLING_FIELDS)
        return replace(self, tangential=NO_TANGENTIAL, rolling=NO_ROLLING, **dict.fromkeys(turning))

    @property
    def inertia_factor(self) -> float:
        """The moment of inertia over m d^2 (``model.inertia``; a disc's 1/8 where unset)."""
        return INERTIA[self.inertia or DEFAULT_INERTIA]

    def tangential_stiffness(self) -> float:
        """The spring k of a pair of the model's grains that the tangential contact and the rolling resistance
        amount to as a time step sees them (``contact.tangential.turning_spring``, ``rolling_spring``: 3 k_t and
        k_roll / 2 for discs), the stiffer of the two. Zero without a tangential law."""
        if not self.rotates:
            return 0.0
        k = turning_spring(TANGENTIAL_LAWS[self.tangential].stiffness(self), self.inertia_factor)
        if self.rolling != NO_ROLLING:
            k = max(k, rolling_spring(self.k_roll, self.inertia_factor))
        return k

    @property
    def normal_stiffness(self) -> float:
        """The stiffness k the kernels give the normal law (k_r for the paper's spring)."""
        return NORMAL_LAWS[self.normal].stiffness(self)

    def time_scale(self) -> tuple[float, float, str]:
        """The linear spring and dashpot (k, c) the contact amounts to where it is stiffest within its law's
        range (the law's reference overlap), and a phrase naming k: the scales a time step must resolve."""
        law = NORMAL_LAWS[self.normal]
        xi = law.reference_overlap * self.diameter
        k = law.tangent(xi, self.normal_stiffness)
        c = DAMPING_LAWS[self.damping].dashpot(self.k_v, xi)
        k_t = self.tangential_stiffness()
        if k_t > k:
            rolls = self.rolling != NO_ROLLING and k_t == rolling_spring(self.k_roll, self.inertia_factor)
            what = f"rolling spring k_roll = {self.k_roll:g} on the spins" if rolls else (
                f"tangential spring k_t = {self.k_t:g} on the contact points, turning")  # fmt: skip
            return k_t, c, f"k = {k_t:.4g} (the {what})"
        if law.reference_overlap == 0.0:
            return k, c, f"k_r = {k:g}"
        return k, c, f"k = {k:.4g} (the {self.normal} contact's dF/dxi at an overlap of {law.reference_overlap:g} D)"

    def head_on(self, speed: float) -> CollisionAnalytic | None:
        """Two of the model's grains meeting head-on at relative speed ``speed``, from the law's closed form
        (None where it has none)."""
        return NORMAL_LAWS[self.normal].head_on(self.normal_stiffness, self.damping, self.k_v, self.mass / 2.0, speed)

    def pair_params(self) -> tuple[float, ...]:
        """The parameters of the extension terms ``physics.pair.EXTRA_TERMS`` (none in the paper's model)."""
        return (0.0, 0.0, 0.0, 0.0)


def k_table(k1: float, k2: float, k_ee: float) -> np.ndarray:
    """k_AA = k_AE = k_AI = k_IE = k1, k_II = k2, k_EE as given (MODEL.md, Eq. 7)."""
    t = np.zeros((N_TYPES, N_TYPES))
    for i, j in ((A, A), (A, E), (A, I), (I, E)):
        t[i, j] = t[j, i] = k1
    t[I, I] = k2
    t[E, E] = k_ee
    return t


# The range of the divisors k_r, m and D (the couplings k1, k2, k_EE, k_v: from 0 to its top). Units are the
# user's (the scenes use D = m = 1), but within this range every derived quantity stays finite in
# float64: D^2 (the area A0), k b_i b_j / r^2 at contact, k_r D^2, omega = sqrt(2 k_r / m), the
# contact time, the sums over 5e7 grains, even with every number at its extreme at once.
MAGNITUDE = (1e-9, 1e9)
MAX_B = 10**6
MAX_CUTOFF = 1e6  # units of D


def _check_number(name: str, value: object, positive: bool = False) -> None:
    """A finite number from 0 to MAGNITUDE's top; when ``positive`` (a divisor: k_r, m, D), within MAGNITUDE.

    A tiny coupling (k1, k2, k_EE, k_v) only makes its force tiny, so those may be as small as they like.
    """
    low, high = MAGNITUDE
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (low <= value <= high) if positive else (0 <= value <= high)
    if not ok:
        span = f"> 0, from {low:g} to {high:g}" if positive else f">= 0, at most {high:g}"
        raise InputError(
            f"model.{name}",
            value,
            f"a finite number {span} (the scenes' units have D = m = 1; beyond this range "
            "derived quantities such as D^2, k/r^2 or sqrt(k_r/m) are not representable)",
        )


def validate_model(m: Model) -> None:
    for field, laws in (("normal", NORMAL_LAWS), ("damping", DAMPING_LAWS)):
        if getattr(m, field) not in laws:
            choices = "; ".join(f"{name!r} ({law.summary})" for name, law in laws.items())
            raise InputError(f"model.{field}", getattr(m, field), f"one of {choices}")
    # A field only some normal law reads is refused with any other: it would be silently ignored.
    for name, law in NORMAL_LAWS.items():
        for field in law.fields:
            if name != m.normal and getattr(m, field, None) is not None:
                raise InputError(f"model.{field}", getattr(m, field), f'unset unless model.normal = "{name}"')
    _validate_tangential(m)
    _validate_rolling(m)
    for name in ("k1", "k2", "k_v"):
        _check_number(name, getattr(m, name))
    for name in ("k_r", "mass", "diameter"):
        _check_number(name, getattr(m, name), positive=True)
    if m.k_EE is not None:
        _check_number("k_EE", m.k_EE)
    if m.youngs_modulus is not None or m.poisson_ratio is not None:
        if m.youngs_modulus is None or m.poisson_ratio is None:
            given, missing = ("youngs_modulus", "poisson_ratio")[:: 1 if m.poisson_ratio is None else -1]
            raise InputError(f"model.{missing}", None, f"set together with model.{given}")
        _check_number("youngs_modulus", m.youngs_modulus, positive=True)
        nu = m.poisson_ratio
        if not isinstance(nu, (int, float)) or isinstance(nu, bool) or not -1.0 < nu <= 0.5:
            raise InputError("model.poisson_ratio", nu, "a number above -1, at most 0.5")
    if m.cutoff is not None:
        c = m.cutoff
        if not isinstance(c, (int, float)) or isinstance(c, bool) or not 1.0 <= c <= MAX_CUTOFF:
            raise InputError(
                "model.cutoff", c, f"a number from 1 to {MAX_CUTOFF:g} (units of D: at least the contact distance)"
            )
    b = m.b
    if (
        not isinstance(b, (tuple, list))
        or len(b) != N_TYPES
        or not all(isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= MAX_B for x in b)
    ):
        names = ", ".join(f"b_{t}" for t in TYPE_NAMES)
        raise InputError("model.b", b, f"positive integers, one per grain type [{names}], each at most {MAX_B:,}")


def _validate_tangential(m: Model) -> None:
    """The tangential law's name, the fields it needs, and none of its fields without it."""
    if m.tangential != NO_TANGENTIAL and m.tangential not in TANGENTIAL_LAWS:
        choices = "; ".join(f"{name!r} ({law.summary})" for name, law in TANGENTIAL_LAWS.items())
        raise InputError("model.tangential", m.tangential, f"'{NO_TANGENTIAL}' (the paper: no friction) or {choices}")
    law = TANGENTIAL_LAWS.get(m.tangential)
    for name in ("k_t", "gamma_t", "mu", "inertia", "friction_variant"):
        if getattr(m, name) is not None and (law is None or name not in law.fields):
            why = "a rotating grain's" if name == "inertia" else "the tangential law's"
            raise InputError(f"model.{name}", getattr(m, name),
                             f"unset unless model.tangential is set ({why} field; now '{m.tangential}')")  # fmt: skip
    if law is None:
        return
    _check_slider(m, "tangential", "k_t", "mu", "gamma_t")
    if m.friction_variant is not None and m.friction_variant not in FRICTION_VARIANTS:
        choices = "; ".join(f"{name!r} ({what})" for name, what in FRICTION_VARIANTS.items())
        raise InputError("model.friction_variant", m.friction_variant, f"one of {choices}")
    if m.inertia is not None and m.inertia not in INERTIA:
        raise InputError("model.inertia", m.inertia, "'disc' (m d^2 / 8) or 'sphere' (m d^2 / 10, LAMMPS's default)")


def _validate_rolling(m: Model) -> None:
    """The rolling law's name, its fields, and none of them without it (it needs a tangential law: rotation)."""
    if m.rolling != NO_ROLLING and m.rolling not in ROLLING_LAWS:
        choices = "; ".join(f"{name!r} ({law.summary})" for name, law in ROLLING_LAWS.items())
        raise InputError("model.rolling", m.rolling, f"'{NO_ROLLING}' or {choices}")
    for name in ROLLING_FIELDS:
        if getattr(m, name) is not None and m.rolling == NO_ROLLING:
            raise InputError(f"model.{name}", getattr(m, name), 'unset unless model.rolling = "sds"')
    if m.rolling == NO_ROLLING:
        return
    if not m.rotates:
        raise InputError("model.rolling", m.rolling, '"none" without a tangential law (model.tangential): rolling '
                         "resistance acts on turning grains")  # fmt: skip
    _check_slider(m, "rolling", "k_roll", "mu_roll", "gamma_roll")


def _check_slider(m: Model, selector: str, stiffness: str, limit: str, dashpot: str) -> None:
    """A spring-dashpot-slider's fields (the tangential law's, the rolling resistance's): its stiffness (> 0) and
    its slider's coefficient (>= 0) set, its dashpot (>= 0) where given."""
    for name in (stiffness, limit):
        if getattr(m, name) is None:
            raise InputError(f"model.{name}", None, f'set with model.{selector} = "{getattr(m, selector)}"')
    _check_number(stiffness, getattr(m, stiffness), positive=True)
    _check_number(limit, getattr(m, limit))
    if getattr(m, dashpot) is not None:
        _check_number(dashpot, getattr(m, dashpot))


def collision_analytic(k_r: float, k_v: float, m1: float, m2: float) -> CollisionAnalytic:
    """Head-on collision of two grains under the linear spring-dashpot: e = exp(-gamma pi / omega), contact
    time pi / omega (MODEL.md)."""
    return linear_collision(k_r, k_v, m1, m2)


def contact_time(model: Model) -> float:
    """Contact time of two grains of the model's mass under the linear spring-dashpot the contact amounts to
    at its stiffest (``Model.time_scale``): the time scale dt must resolve."""
    k, c, _ = model.time_scale()
    return collision_analytic(k, c, model.mass, model.mass).contact_time
