"""One system per thread, its pairs in vector lanes: the register layout's step for one strip
(``Simulation(kernel="pairs")``: ``registers.step`` with ``way="pairs"``, which calls the ti.funcs here).

The register loop (:mod:`taigran.engine.registers`) visits each pair once, one at a time: a scalar
sqrt and divide per pair, ~45 instructions, and a contact branch in every pair (taking it out of
the row loop, into a candidate list, gained 23 %: its misses, inferred; this VM has no counters). Here each
row i of the pair triangle (partners j > i) runs in vector lanes over j, as a plain loop whose trip
count is a multiple of ``LANES`` (the positions are padded with ``PAD`` far-away dummy grains), which
LLVM packs into 256-bit vectors: the sqrt and the divides of four pairs at once, branch-free
(``ti.select``). Contacts come from a candidate list: every pair closer than its contact distance
plus ``SKIN``, rebuilt whenever a grain has moved ``0.45 SKIN`` since it was built, so it holds every
pair that can touch. Each row's leading chunks of lanes, up to its last candidate, compute contact
and binding for every lane; the rest, binding only. Grain i's own sum then runs in ascending j and its
reactions onto its partners in aligned lanes (aligned so that each vector load meets one earlier vector
store: a load across two stores cannot be forwarded and stalls). A lattice in its usual order, like the
paper's strip, has its candidates among a row's first few partners; a random cluster's spread over whole
rows, where nearly every lane pays the contact's divides.

It sums every grain's force in ``sums.pairs_once``'s order from the same pair forces, so the bits equal
the register loop's (tests/test_pairs_kernel.py, on strips and on random clusters). The finiteness test
after a step is one vector probe (``x * 0`` is NaN exactly where x is not finite); the grain is looked
for only when it fires.

Measured on one strip, one core: benchmarks/RESULTS.md sections 7 and 12. A second way of using the
candidates, "listed" (the row's candidates one by one, their divides spent only where a pair touches,
then the sums scalar), ran alongside until 2026-12-24 for systems not in lattice order. Side by side in
one process (one thread, AMD EPYC, best of 9), it was 0.84x / 0.80x this way on the strip (Gear-5 /
Verlet) and 1.05x / 0.93x on a random 15-grain cluster. It won no named workload by the 10 % a loop must
earn, and was folded into this one. Tried and dropped, side by side in one process: the contact computed
branch-free for every pair (0.86x the register loop: 3 divides a pair instead of ~1.4), lanes with the
contact test as a branch inside the row (1.0x: the branch is missed), all rows' pair forces in one table
before any sum (0.80x, 13-15 s compile: Taichi's large local arrays), row i + 1's lanes interleaved with
row i's sums (LLVM then vectorized the wrong loops: 0.8x), rows i and i + 1 in one stream of lanes (1.0x,
a 10 s compile), a branch-free compaction of the touching candidates (0.82x), the rows unrolled (1.02x,
16 s), the state padded to 16 grains (0.96x), the own sum added chunk by chunk inside explicit lane loops
(0.95x), each grain corrected and predicted as soon as its row is done, to overlap the integrator with
the divides (0.65x: the state then lives in memory), the sums a row behind the lanes in a second buffer
(0.94x), exact trip counts with a scalar remainder instead of dummy lanes (0.94x), tree reductions for
the skin check and the probe (1.0x), x and y in one vector of 2N for the integrator (1.0x).
Cold compile of one kernel: 3-6 s (registers: 2-4 s), measured on a fresh cache on the loaded machine.

Not here: the event-aware step (``events``): use ``kernel="registers"``.
"""

import numpy as np
import taichi as ti

from ..model import N_TYPES
from ..physics import pair
from ..physics.pair import binding_force, binds, contact_distance, engaged_contact_force, touching

LANES = 4  # float64 lanes of a 256-bit vector: the width LLVM packs to on this CPU backend
PAD = LANES - 1  # dummy lanes after the last grain: a row's last chunk may reach N - 1 + PAD
SKIN = 0.1  # of the smallest diameter: a pair farther apart than its contact distance plus this is not a candidate
FAR = 1.0e6  # dummy grains sit FAR apart from each other and from the system (their forces are discarded)


@ti.func
def _pick(g, row: ti.template(), t: ti.template()):
    """``row[g]`` for a type g: one nested select over the types t.. (``row``: a local vector, indexed statically)."""
    if ti.static(t == N_TYPES - 1):
        return row[t]
    else:
        return ti.select(g == t, row[t], _pick(g, row, t + 1))


@ti.func
def _lane_binding(f, rij, dist, g, krow: ti.template(), rc):
    """``f`` plus the binding where the pair binds, branch-free (``pair_force``'s order), and the binding itself;
    ``g`` is the partner's type, ``krow`` the row of ``kbb`` of grain i's type."""
    # One select expression over the types, nested by recursion (no variable reassigned): the same chain
    # built by reassigning kb in a static loop cost the pairs kernel 6-15 % on one strip (Verlet, side by side).
    kb = _pick(g, krow, 0)  # kbb[gt[i], gt[j]]
    bf = binding_force(rij, dist, kb)
    bind = binds(kb, dist, rc)
    return ti.Vector([ti.select(bind, f.x + bf.x, f.x), ti.select(bind, f.y + bf.y, f.y)]), bf


@ti.func
def row_chunks_of(rx0, ry0, diam, skin, ca: ti.template(), N: ti.template()):
    """``ca[i]``: how many leading chunks of ``LANES`` partners of row i hold every pair closer than contact + skin."""
    for i in range(N):
        last = 0
        for j in range(i + 1, N):
            dist = ti.Vector([rx0[i] - rx0[j], ry0[i] - ry0[j]]).norm()
            if touching(dist, contact_distance(diam[i], diam[j]) + skin):
                last = j - i
        ca[i] = (last + LANES - 1) // LANES


@ti.func
def lane_forces(px, py, pvx, pvy, gt, dp, kbb, rc, k_r, k_v, inv_dt, params, fr_x: ti.template(),
                fr_y: ti.template(), ca: ti.template(), N: ti.template(), NP: ti.template(),
                    law: ti.template()):  # fmt: skip
    """Every grain's force (N lanes) from the padded positions and velocities (``NP`` lanes), each row's contacts
    in the lanes of its ``ca[i]`` leading chunks and the reactions in aligned lanes (``fr_*``: row buffers of at
    least max(NP, RW) lanes, ``ti.template()``: written in place); the same bits as ``sums.pairs_once``."""
    # LLVM runs the reaction loop two vectors at a time: whole multiples of 2 LANES leave no scalar remainder
    # (measured 1.04x the step against multiples of LANES)
    RW = ti.static((N + 2 * LANES - 1) // (2 * LANES) * (2 * LANES))
    rfx = ti.Vector.zero(float, RW)
    rfy = ti.Vector.zero(float, RW)
    fx = ti.Vector.zero(float, N)
    fy = ti.Vector.zero(float, N)
    for i in range(N):
        xi, yi, vxi, vyi, di, ti_ = px[i], py[i], pvx[i], pvy[i], dp[i], gt[i]
        krow = ti.Vector([kbb[ti_, q] for q in ti.static(range(N_TYPES))])
        na = ca[i] * LANES
        # A. the leading chunks, where the candidates are: contact and binding, branch-free (every lane pays the
        # contact's two divides; a lane that does not touch discards it)
        for jj in range(na):
            if True:
                j = i + 1 + jj
                rij = ti.Vector([xi - px[j], yi - py[j]])
                dist = rij.norm()
                z = ti.zero(rij)
                reach = contact_distance(di, dp[j])
                dr1 = ti.Vector([vxi - pvx[j], vyi - pvy[j]])
                c = engaged_contact_force(rij, dr1 * inv_dt, dist, reach, k_r, k_v, law)
                touch = touching(dist, reach)
                f = ti.Vector([ti.select(touch, z.x + c.x, z.x), ti.select(touch, z.y + c.y, z.y)])
                if ti.static(law.binding):
                    f, _ = _lane_binding(f, rij, dist, gt[j], krow, rc)
                fr_x[j], fr_y[j] = f.x, f.y
        # B. the rest: binding only
        for jj in range(na, (N - 1 - i + PAD) // LANES * LANES):
            if True:
                j = i + 1 + jj
                rij = ti.Vector([xi - px[j], yi - py[j]])
                dist = rij.norm()
                z = ti.zero(rij)
                f = z
                if ti.static(law.binding):
                    f, _ = _lane_binding(z, rij, dist, gt[j], krow, rc)
                fr_x[j], fr_y[j] = f.x, f.y
        if ti.static(len(pair.EXTRA_TERMS) > 0):  # read at compile time, as every loop reads it
            for j in range(i + 1, N):
                rij = ti.Vector([xi - px[j], yi - py[j]])
                dist = rij.norm()
                reach = contact_distance(di, dp[j])
                dr1 = ti.Vector([vxi - pvx[j], vyi - pvy[j]])
                f = ti.Vector([fr_x[j], fr_y[j]])
                for term in ti.static(pair.EXTRA_TERMS):
                    f += term[0](rij, dr1 * inv_dt, dist, reach, params)
                fr_x[j], fr_y[j] = f.x, f.y
        # grain i's own terms, ascending j, from the reactions of the rows before
        ax, ay = rfx[i], rfy[i]
        for j in range(i + 1, N):
            ax += fr_x[j]
            ay += fr_y[j]
        fx[i], fy[i] = ax, ay
        # the reactions in aligned lanes (x - (+0.0) is x: the lanes at j <= i subtract nothing)
        c0 = (i + 1) // (2 * LANES) * (2 * LANES)
        for cc in range(RW - c0):
            q = c0 + cc
            keep = q > i
            rfx[q] -= ti.select(keep, fr_x[q], 0.0)
            rfy[q] -= ti.select(keep, fr_y[q], 0.0)
    return fx, fy


@ti.func
def candidate_lists(diam, N: ti.template(), NP: ti.template(), on: ti.template()):
    """What the lanes keep between steps: the reactions' aligned buffers, each row's chunk count, the padded
    diameters, the skin and the squared drift that rebuilds the candidates; one-element stand-ins when not ``on``."""
    if ti.static(on):
        NB = ti.static(max(NP, (N + 2 * LANES - 1) // (2 * LANES) * (2 * LANES)))  # the aligned reactions
        dp = ti.Vector([diam[q] for q in ti.static(range(N))] + [1.0 for q in ti.static(range(PAD))])
        dmin = diam[0]
        for i in range(N):
            dmin = ti.min(dmin, diam[i])
        skin = SKIN * dmin
        return (ti.Vector.zero(float, NB), ti.Vector.zero(float, NB), ti.Vector.zero(ti.i32, N), dp, skin,
                (0.45 * skin) ** 2)  # fmt: skip
    else:
        return (ti.Vector.zero(float, 1), ti.Vector.zero(float, 1), ti.Vector.zero(ti.i32, 1),
                ti.Vector.zero(float, 1), 0.0, 0.0)  # fmt: skip


def advance(*args) -> None:
    """The ``pairs`` kernel: ``registers.step``'s arguments but ``way`` (the same bits; no ``events``)."""
    from .registers import step  # registers imports this module's lanes

    step(*args, "pairs")


def row_chunks(positions: np.ndarray, diameters: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row i of the pair triangle: the leading chunks of ``LANES`` partners that hold its contact candidates
    (closer than contact + ``SKIN`` of the smallest diameter), as ``row_chunks_of`` counts them, and how many
    candidates it has."""
    x = np.asarray(positions, dtype=float)
    d = np.asarray(diameters, dtype=float)
    dist = np.linalg.norm(x[:, None] - x[None], axis=-1)
    near = touching(dist, contact_distance(d[:, None], d[None]) + SKIN * d.min())
    near = np.triu(near, 1)
    offsets = np.arange(len(x))[None, :] - np.arange(len(x))[:, None]
    last = np.where(near, offsets, 0).max(axis=1, initial=0)
    return -(-last // LANES), near.sum(axis=1)
