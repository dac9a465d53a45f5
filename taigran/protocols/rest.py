"""The rest length L* of a strip: the length its end columns settle at when nothing holds them.

The binding pulls every strip shorter than the touching lattice (L0 = (columns - 1) D cos(pi/6)):
by about 6e-4 L0 at the paper's k1 = 1e-2, more for larger k1. A strain window fixed relative to
L0 therefore samples each system at a different distance from its own rest state. This module
measures L* two ways, each batched (every variant in one engine batch):

- :func:`rest_lengths` (the definition used by ``protocol.strain_origin = "rest"``): settle the
  strip from the lattice with every grain free (the end columns too, in x and y) by FIRE to
  ``protocol.force_tol``, then L* = mean x of the right end column - mean x of the left end column.
  That is the length ``strained_positions`` sets, L = L0 (1 + s) being the x distance of the two
  end columns (all grains of a held end column share one x).
- :func:`rest_length_by_root` (the check): the root of the settled tension F(L) of the strip with
  its end columns held as the strain protocol holds them (``protocol.ends``), by secant steps on
  a pair of lengths around a guess (F is linear in L on the contact branch round the root).

The two differ only by what holding does to an end column: held, its grains share one x and only
their total x-force vanishes at the root; free, each grain's own force vanishes and the grains of
a column may settle at slightly different x (``RestLengths.end_spread`` says by how much).

With a tangential law (friction) both settle the model without it (``Model.frictionless``): FIRE does
not move the angles, and a frictionless static state, every grain at rest with no tangential
displacement stored, is a static state of the frictional strip too (no tangential force, no torque).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..config import Scene
from ..engine import FREE, LEFT_END, NOT_END, RIGHT_END, SystemSpec
from ..errors import InputError
from ..lattice import Lattice, parse_config
from .settle import Measured, Variant, default_variants, settle_and_measure, strain_systems


@dataclass
class RestLengths:
    """The free-ended settle of each variant: L*, and how well it settled."""

    L_star: np.ndarray  # (V,) mean x of the right end column - mean x of the left end column
    L0: float  # the lattice length
    converged: np.ndarray  # (V,) FIRE met protocol.force_tol
    residual: np.ndarray  # (V,) the largest residual force on a grain
    contacts: np.ndarray | None  # (V,) pairs in contact at rest
    end_spread: np.ndarray  # (V,) the largest x spread among the grains of one end column
    F_left: np.ndarray  # (V,) the x-force of the others on the left end column (~0: it is free)
    F_right: np.ndarray
    method: str = "free"  # "root": L_star is the root of the held F(L), started from the free settle's
    L_free: np.ndarray | None = None  # the free settle's L* (method "root")

    @property
    def relative(self) -> np.ndarray:
        """L* / L0 - 1."""
        return self.L_star / self.L0 - 1.0


def end_distance(positions: np.ndarray, lattice: Lattice) -> np.ndarray:
    """L of each system: the mean x of the right end column minus that of the left. positions: (B, N, 2)."""
    x = np.asarray(positions, dtype=float)[..., 0]
    return x[:, lattice.right].mean(axis=1) - x[:, lattice.left].mean(axis=1)


def free_end_systems(scene: Scene, variants: list[Variant] | None = None) -> tuple[Lattice, list[SystemSpec]]:
    """One system per variant at the lattice positions, nothing held (the end columns marked as ends)."""
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    variants = variants if variants is not None else default_variants(scene)
    end = np.where(lattice.left, LEFT_END, np.where(lattice.right, RIGHT_END, NOT_END))
    specs = []
    for k, var in enumerate(variants):
        try:
            types = parse_config(var.config, lattice, f"variant {k}")
        except InputError as exc:
            raise InputError(exc.field, exc.value, exc.valid, scene.source) from None
        hold = np.full(lattice.n, FREE)
        label = {**var.label, "config": var.config, "variant": k, "strain": 0.0}
        specs.append(SystemSpec(lattice.positions.copy(), types, var.model.frictionless(), hold=hold, end=end,
                                label=label))  # fmt: skip
    return lattice, specs


def settle_free(
    scene: Scene,
    variants: list[Variant] | None = None,
    observers=None,
    resume: dict | None = None,
) -> RestLengths:
    """Settle every variant with free ends by FIRE (protocol.force_tol, capped at protocol.t_final)."""
    lattice, specs = free_end_systems(scene, variants)
    m: Measured = settle_and_measure(
        scene, specs, "fire", observers, resume=resume, label=f"rest length (FIRE, free ends, {len(specs)} variants)"
    )
    if m.positions is None:
        raise InputError("assembly", lattice.n, "a strip of at most 2000 grains to measure its rest length")
    x = m.positions[..., 0]
    spread = np.maximum(np.ptp(x[:, lattice.left], axis=1), np.ptp(x[:, lattice.right], axis=1))
    return RestLengths(
        L_star=end_distance(m.positions, lattice),
        L0=lattice.L0,
        converged=np.asarray(m.settled, bool),
        residual=m.residual,
        contacts=m.contacts,
        end_spread=spread,
        F_left=m.F_left,
        F_right=m.F_right,
    )


def rest_state(
    scene: Scene, variants: list[Variant] | None = None, observers=None, resume: dict | None = None
) -> RestLengths:
    """The rest lengths by ``protocol.rest_method``: "free" (the free-ended settle) or "root" (that
    refined to the root of the held strip's F(L), two secant rounds: F = 0 at e = 0 to the settle
    tolerance)."""
    free = settle_free(scene, variants, observers, resume)
    if getattr(scene.protocol, "rest_method", "free") != "root":
        return free
    root = rest_length_by_root(scene, variants, guess=free.L_star, rounds=2)
    # A root the secant did not pin down (stalled, diverging, or across a kink) is no rest length:
    # the variant is reported as not converged, with the free settle's L* kept beside it.
    converged = free.converged & root.converged
    return dataclasses.replace(free, L_star=root.L_root, method="root", L_free=free.L_star, converged=converged)


def rest_lengths(scene: Scene, variants: list[Variant] | None = None) -> np.ndarray:
    """L* of each variant (free-ended FIRE settle; see the module docstring), shape (V,)."""
    return settle_free(scene, variants).L_star


@dataclass
class RootResult:
    """The root of the held strip's settled F(L), per variant, and the last secant pair."""

    L_root: np.ndarray  # (V,)
    L0: float
    L_pair: np.ndarray  # (V, 2) the last two lengths
    F_pair: np.ndarray  # (V, 2) the settled tension there
    contacts_pair: np.ndarray | None  # (V, 2)
    rounds: int
    last_move: np.ndarray | None = None  # (V,) how far the last secant step moved the root

    @property
    def converged(self) -> np.ndarray:
        """(V,) a finite root from a pair with distinct tensions on one branch, which the last secant
        step moved by no more than the pair's half-width (so the pair brackets it to the settle
        tolerance); False where the search stalled, diverged or crossed a kink."""
        half = np.abs(self.L_pair[:, 1] - self.L_pair[:, 0]) / 2
        move = np.zeros_like(half) if self.last_move is None else self.last_move
        distinct = self.F_pair[:, 1] != self.F_pair[:, 0]
        return np.isfinite(self.L_root) & distinct & (move <= half) & self.one_branch

    @property
    def one_branch(self) -> np.ndarray:
        """(V,) the last pair's two states have the same contacts (else the secant root mixes two branches)."""
        if self.contacts_pair is None:
            return np.ones(len(self.L_root), bool)
        return self.contacts_pair[:, 0] == self.contacts_pair[:, 1]


def held_tension(scene: Scene, variants: list[Variant], lengths: np.ndarray) -> tuple[np.ndarray, Measured]:
    """The settled tension (and the measurement) of each variant held at each of its lengths (V, K).

    One batch: variant v at L = lengths[v, k], end columns held as ``protocol.ends``, FIRE to
    ``protocol.force_tol``.
    """
    lengths = np.asarray(lengths, dtype=float)
    V, K = lengths.shape
    proto = scene.protocol
    # strain_systems sets L = rest_k (1 + e): a unit rest length and e = L - 1 place each system at L.
    specs = []
    for v in range(V):
        # (the lattice's own rest length: a perturbed start, protocol.perturb, is the held strips' alone)
        sub = dataclasses.replace(proto, strains=(lengths[v] - 1.0).tolist(), perturb=0.0)
        var = dataclasses.replace(variants[v], model=variants[v].model.frictionless())
        _, sp = strain_systems(dataclasses.replace(scene, protocol=sub), [var], rest=np.ones(1))
        for s in sp:
            s.label["variant"] = v
        specs += sp
    m = settle_and_measure(scene, specs, "fire", label=f"rest length (root of F(L), {len(specs)} systems)")
    return m.F.reshape(V, K), m


def rest_length_by_root(
    scene: Scene,
    variants: list[Variant] | None = None,
    guess: np.ndarray | None = None,
    step: float = 1e-5,
    rounds: int = 3,
) -> RootResult:
    """The length where the held strip's settled tension is zero, by secant steps (the check on L*).

    Starts from ``guess`` (default: :func:`rest_lengths`) and the pair guess (1 -/+ step); each round
    settles both lengths of every variant in one batch and moves to the secant root, with the next pair
    at the root (1 -/+ step / 10^round). F is linear in L on the contact branch, so a pair on that
    branch gives the root to the settle tolerance; ``RootResult.one_branch`` says whether the last pair's
    contact counts agree (a root on a kink is not a rest length of one branch).
    """
    variants = variants if variants is not None else default_variants(scene)
    lattice = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter)
    centre = np.asarray(rest_lengths(scene, variants) if guess is None else guess, dtype=float)
    pair = F = contacts = None
    for r in range(rounds):
        h = step / 10**r
        pair = centre[:, None] * np.array([1.0 - h, 1.0 + h])[None, :]
        F, m = held_tension(scene, variants, pair)
        contacts = None if m.contacts is None else m.contacts.reshape(pair.shape)
        before = centre
        with np.errstate(divide="ignore", invalid="ignore"):  # equal tensions: flagged by RootResult.converged
            centre = pair[:, 0] - F[:, 0] * (pair[:, 1] - pair[:, 0]) / (F[:, 1] - F[:, 0])
        move = np.abs(centre - before)
    return RootResult(centre, lattice.L0, pair, F, contacts, rounds, move)
