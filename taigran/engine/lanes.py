"""Systems in SIMD lanes: each thread steps LANES systems of a batch at once, one system per lane.

The register loop (:mod:`taigran.engine.registers`) gives a thread one system; its step is a chain
of dependent scalar operations (each grain's force summed pair after pair, a branch per contact),
so the core waits on latencies. Here a thread holds LANES systems of equal grain count side by
side: every local array is indexed ``[grain * LANES + lane]``, and every operation of the scalar
step sits in a short loop over the lanes (``for lane in range(LANES)``, a runtime loop of constant
trip count) that LLVM's loop vectorizer packs into SIMD instructions (4 f64 a ymm register: LLVM
prefers 256-bit vectors on this Xeon). Writing the lanes as ``ti.Vector(LANES)`` arithmetic
instead unrolls everything in Taichi's IR: 75 s to compile. The lanes are independent chains for
the out-of-order core, and a divide or square root packs 4 to an instruction.

Each lane does the operations of the register loop in the same order, so every system's bits are
those of the scalar layout (tests/test_lanes.py): the integrator's ``predict`` / ``correct`` and the
check rules (``checks.next_step``, ``after_step``, ``judge``, ``add_pair_check``, ``add_quiet``) are
the shared ``ti.func``s; the pair law is written out here lane-wise because the scalar one branches
(``dist < reach``) and a branch does not pack: both sides are computed and ``ti.select`` keeps the
taken one, whose bits are the branch's. Only a NaN's sign may differ (IEEE 754 leaves it open).
Where no lane of a pair has a contact (or a binding) its divides are skipped, as the scalar loop
skips them: the divider is what bounds a step (benchmarks/RESULTS.md, section 6).

A lane whose system stopped (settled, capped, diverged) or that pads the last group (n_active not a
multiple of LANES) computes along but keeps its state: every store is selected by the lane's
``go`` mask, and a padding lane is never written back.

With a tangential law the angles are lane arrays too, and each pair's tangential terms are computed in every
lane where some lane's pair touches (``_tangential_lanes``: the law ``pair.tangential_pair_force`` compiled with
its choices as selects, ``PairLaw.selects``, so that its lane loop packs), into sums of their own that are added
to the normal ones as the gather adds them; a lane that does not step writes none of its contacts'
displacements. The event-aware step (``events``) is not
built here: :func:`advance` refuses it.
"""

import dataclasses

import taichi as ti

from ..errors import InputError
from ..integrators import SCHEMES
from ..integrators.gear5 import middle_rate
from ..physics import pair
from ..physics.contact.tangential import NO_ROLLING
from .checks import add_pair_check, add_quiet, after_step, fold_turning, judge, next_step
from .rotation import N_CONSTANTS
from .state import free_axes

# f64 lanes of the machine's widest SIMD register (AVX-512: 8); the same for every machine so that a
# kernel compiles the same everywhere (a narrower machine splits each lane vector in two).
LANES = 8
# The lane count for small batches: one ymm register's worth (LLVM packs 4 f64 an instruction here).
NARROW = 4
# A padding lane's status: anything but RUNNING stops it at its first next_step.
_PADDING = -1


def lanes_for(n_systems: int, threads: int) -> int:
    """Lanes a thread for a batch of n_systems: LANES, or NARROW where a batch of LANES-lane groups
    would leave a thread idle or most lanes padding (a group costs its lanes' work, used or not)."""
    return NARROW if n_systems <= NARROW or -(-n_systems // LANES) < threads else LANES


def _lanes(st) -> int:
    from .. import backend

    return lanes_for(st.B, backend.cpu_threads())


def spread(n_active: int, lanes: int) -> int:
    """The parallel loop's spread for n_active systems in groups of ``lanes`` (``backend.spread``)."""
    from .. import backend

    return backend.spread(-(-n_active // lanes))


def stride(n_active: int) -> int:
    """``spread`` for LANES lanes (batched's hook; :func:`advance` spreads by its own lane count)."""
    return spread(n_active, LANES)


def advance(st, rot, led, active, n_active, stride, n_steps, settle, check_every, f_tol, ke_tol, guard, rise,
            overlap_limit, N, scheme, law, events):  # fmt: skip
    """Up to n_steps steps of the systems ``active[0:n_active]``, in groups of ``lanes_for(B)`` lanes a
    thread; the arguments of ``registers.advance`` (``stride`` is recomputed for the lane count).
    ``events`` (the event-aware Verlet step) is not built for lanes. Where the law turns the grains ``rot`` (an
    ``engine.rotation.RotationState``) holds their angles and the contacts' displacements. ``led`` is unread:
    this kernel books no energy ledger (``BatchedEngine.record_dissipation`` takes the pairs kernel instead)."""
    assert not law.ledger, "the lanes kernel books no ledger"
    if events:
        raise InputError("kernel", "lanes", "'registers' with integrator.events (the lanes kernel has no event step)")
    from .. import backend

    if backend.actual_arch() != "cpu":
        # A step of LANES systems runs LANES times the loop iterations that batched.vulkan_launch_steps
        # budgets for (lavapipe ends a shader's loops silently past 65,535), and a GPU wants no 8-system
        # thread: the lanes are a CPU layout.
        raise InputError("kernel", "lanes", f"'registers' on {backend.actual_arch()} (the lanes kernel is for the CPU)")
    lanes = _lanes(st)  # by the batch, not n_active: a batch whose systems settle compiles no second kernel
    if law.rotating:  # the tangential law as selects: its loop over the lanes packs (PairLaw.selects)
        law = dataclasses.replace(law, selects=True)
    # Taichi's CFG pass took 25 of the 28 s this kernel needs to compile with it (backend.without_cfg_pass)
    with backend.without_cfg_pass():
        _advance(st, rot, active, n_active, spread(n_active, lanes), n_steps, settle, check_every, f_tol,
                 ke_tol, guard, rise, overlap_limit, N, scheme, law, lanes)  # fmt: skip


@ti.func
def _keep_unless(on, q, a0, a1, a2, a3, a4, a5, r0: ti.template(), r1: ti.template(), r2: ti.template(),
                 r3: ti.template(), r4: ti.template(), r5: ti.template(), gear: ti.template()):  # fmt: skip
    """``r_n[q] = a_n`` where the lane steps (``on``); a lane that does not step keeps its state (r3..r5: Gear only)."""
    r0[q], r1[q], r2[q] = ti.select(on, a0, r0[q]), ti.select(on, a1, r1[q]), ti.select(on, a2, r2[q])
    if ti.static(gear):
        r3[q], r4[q], r5[q] = ti.select(on, a3, r3[q]), ti.select(on, a4, r4[q]), ti.select(on, a5, r5[q])


@ti.func
def _pair_lanes(st: ti.template(), L: ti.template(), i, j, N: ti.template(), bs: ti.template(), px: ti.template(),
                py: ti.template(), pd: ti.template(), kbp: ti.template(), rc: ti.template(), k_r: ti.template(),
                k_v: ti.template(), r1x: ti.template(), r1y: ti.template(), diam: ti.template(),
                inv_dt: ti.template(), accx: ti.template(), accy: ti.template(), nfx: ti.template(),
                nfy: ti.template(), contact: ti.template(), bind: ti.template(), law: ti.template()):  # fmt: skip
    """Pair (i, j) in every lane (``pair.pair_force`` with BY_OVERLAP, lane-wise): the contact where
    dist < reach (``contact``: some lane has one), the binding where kbb != 0 and dist < rc (``bind``:
    some lane has one), any extension term; into grain i's sums (acc) and, as the reaction, grain j's
    (nf). Both sides of each choice are computed and ``ti.select`` keeps the taken one."""
    for lane in range(L):
        qi, qj = i * L + lane, j * L + lane
        rx, ry, dist = px[lane], py[lane], pd[lane]
        f_x, f_y = rx * 0.0, ry * 0.0  # pair_force starts from ti.zero(rij), which is rij * 0: a NaN stays
        rij = ti.Vector([rx, ry])
        if ti.static(contact):
            reach = pair.contact_distance(diam[qi], diam[qj])
            vij = ti.Vector([r1x[qi] - r1x[qj], r1y[qi] - r1y[qj]]) * inv_dt[lane]
            fc = pair.engaged_contact_force(rij, vij, dist, reach, k_r[lane], k_v[lane], law)
            touch = pair.touching(dist, reach)
            f_x = ti.select(touch, f_x + fc.x, f_x)
            f_y = ti.select(touch, f_y + fc.y, f_y)
        if ti.static(bind):
            kb = kbp[(i * N + j) * L + lane]
            bound = pair.binds(kb, dist, rc[lane])
            fb = pair.binding_force(rij, dist, kb)
            f_x = ti.select(bound, f_x + fb.x, f_x)
            f_y = ti.select(bound, f_y + fb.y, f_y)
        for term in ti.static(pair.EXTRA_TERMS):
            dr1 = ti.Vector([r1x[qi] - r1x[qj], r1y[qi] - r1y[qj]])
            e = term[0](rij, dr1 * inv_dt[lane], dist, pair.contact_distance(diam[qi], diam[qj]),
                        st.pair_params[bs[lane]])  # fmt: skip
            f_x += e.x
            f_y += e.y
        accx[lane] += f_x
        accy[lane] += f_y
        nfx[qj] -= f_x
        nfy[qj] -= f_y


@ti.func
def _tangential_lanes(rot: ti.template(), L: ti.template(), i, j, bs: ti.template(), go: ti.template(),
                      px: ti.template(), py: ti.template(), pd: ti.template(), r1x: ti.template(), r1y: ti.template(),
                      m1x: ti.template(), m1y: ti.template(),
                      ang1: ti.template(), diam: ti.template(), tcs: ti.template(), k_r: ti.template(),
                      k_v: ti.template(), dt: ti.template(), inv_dt: ti.template(), atx: ti.template(),
                      aty: ti.template(), atq: ti.template(), tx: ti.template(), ty: ti.template(),
                      tqn: ti.template(), law: ti.template()):  # fmt: skip
    """Pair (i, j)'s tangential terms in every lane (``sums.tangential_once``'s, lane-wise: the law
    ``pair.tangential_pair_force``, whose choices are selects): into the sums where the lane's system steps and the
    pair touches, the pair's displacements rewritten there (``RotationState.keep_pair``, ``forget_pair``), left
    alone where the lane does
    not step: grain i's terms into its row's sums ``atx``, ``aty``, ``atq`` (as ``_pair_lanes``'s acc), j's into
    ``tx``, ``ty``, ``tqn``. The stored displacements are loaded, and the new ones stored, in loops of their own,
    so that the law's loop packs."""
    rolls = ti.static(law.rolling != NO_ROLLING)
    st_, sr_ = ti.Vector.zero(float, L), ti.Vector.zero(float, L)  # the stored displacements, lane-wise
    for lane in range(L):
        b = bs[lane]
        st_[lane] = rot.xi_t[b, i, j]
        if ti.static(rolls):
            sr_[lane] = rot.xi_r[b, i, j]
    on = ti.Vector.zero(ti.i32, L)
    slid = ti.Vector.zero(ti.i32, L)
    for lane in range(L):
        qi, qj = i * L + lane, j * L + lane
        rij, dist = ti.Vector([px[lane], py[lane]]), pd[lane]
        reach = pair.contact_distance(diam[qi], diam[qj])
        dr1 = ti.Vector([r1x[qi] - r1x[qj], r1y[qi] - r1y[qj]])
        dv = ti.Vector([m1x[qi] - m1x[qj], m1y[qi] - m1y[qj]])
        tc = ti.Vector([tcs[c * L + lane] for c in ti.static(range(N_CONSTANTS))])
        fs, tq_i, tq_j, xi_t, xi_r, slides, lost = pair.tangential_pair_force(
            rij, dist, dr1, dv, reach, diam[qi], diam[qj], ang1[qi] * inv_dt[lane], ang1[qj] * inv_dt[lane],
            st_[lane], sr_[lane], k_r[lane], k_v[lane], tc, dt[lane], inv_dt[lane], law, True)  # fmt: skip
        touch = pair.touching(dist, reach) & (go[lane] != 0)
        on[lane] = ti.cast(touch, ti.i32)
        slid[lane] = ti.cast(slides, ti.i32)
        # (a sum from +0 never holds -0, so adding +0 where the pair is apart keeps tangential_once's bits)
        atx[lane] += ti.select(touch, fs.x, 0.0)
        aty[lane] += ti.select(touch, fs.y, 0.0)
        atq[lane] += ti.select(touch, tq_i, 0.0)
        tx[qj] -= ti.select(touch, fs.x, 0.0)
        ty[qj] -= ti.select(touch, fs.y, 0.0)
        tqn[qj] += ti.select(touch, tq_j, 0.0)
        st_[lane], sr_[lane] = xi_t, xi_r
    for lane in range(L):
        if go[lane] != 0:
            b = bs[lane]
            if on[lane] != 0:
                if ti.static(law.sliding_record):
                    rot.record_contact(b, slid[lane] != 0)
                rot.keep_pair(b, i, j, st_[lane], sr_[lane])
            else:
                rot.forget_pair(b, i, j)


@ti.func
def _apart_lanes(rot: ti.template(), L: ti.template(), i, j, bs: ti.template(), go: ti.template()):
    """Pair (i, j) apart in every lane: the stepping lanes' systems keep nothing of it (``forget_pair``)."""
    for lane in range(L):
        if go[lane] != 0:
            rot.forget_pair(bs[lane], i, j)


@ti.kernel
def _advance(st: ti.template(), rot: ti.template(), active: ti.template(), n_active: ti.i32, stride: ti.i32,
             n_steps: ti.i64,
             settle: ti.i32, check_every: ti.i64, f_tol: float, ke_tol: float, guard: float, rise: float,
             overlap_limit: float, N: ti.template(), scheme: ti.template(), law: ti.template(),
             lanes: ti.template()):  # fmt: skip
    L = ti.static(lanes)
    NL = ti.static(N * lanes)
    gear = ti.static(SCHEMES[scheme].ORDER > 3)
    turning = ti.static(law.rotating)
    NR = ti.static(NL if turning else 1)  # the turning arrays' size (one-element stand-ins where nothing turns)
    n_groups = (n_active + L - 1) // L
    for t in range(n_groups * stride):
        if t % stride != 0:
            continue
        g = t // stride
        # ---- the group's systems: lane l runs active[g L + l]; a padding lane reads the group's first
        used = ti.Vector.zero(ti.i32, L)
        bs = ti.Vector.zero(ti.i32, L)
        dt, inv_dt, half_dt2 = ti.Vector.zero(float, L), ti.Vector.zero(float, L), ti.Vector.zero(float, L)
        k_r, k_v, rc, c0 = (
            ti.Vector.zero(float, L),
            ti.Vector.zero(float, L),
            ti.Vector.zero(float, L),
            ti.Vector.zero(float, L),
        )
        status = ti.Vector.zero(ti.i32, L)
        steps = ti.Vector.zero(ti.i64, L)
        cap = ti.Vector.zero(ti.i64, L)
        for lane in range(L):
            s = g * L + lane
            b = active[g * L]
            status[lane] = _PADDING
            if s < n_active:
                b = active[s]
                used[lane] = 1
                status[lane] = st.status[b]
            bs[lane] = b
            dt[lane] = st.dt[b]
            inv_dt[lane] = 1.0 / dt[lane]
            half_dt2[lane] = 0.5 * dt[lane] * dt[lane]
            k_r[lane], k_v[lane], rc[lane], c0[lane] = st.k_r[b], st.k_v[b], st.rc[b], st.c0[b]
            steps[lane] = st.steps[b]
            cap[lane] = st.max_steps[b]

        # ---- load: one array per derivative and coordinate, [grain * LANES + lane]
        r0x, r0y = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        r1x, r1y = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        r2x, r2y = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        r3x, r3y = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        r4x, r4y = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        r5x, r5y = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        fx, fy = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)  # the last step's force, kept per lane
        nfx, nfy = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)  # this step's force sums
        mass, diam = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        freex, freey = ti.Vector.zero(float, NL), ti.Vector.zero(float, NL)
        h2m = ti.Vector.zero(float, NL)
        gt = ti.Vector.zero(ti.i32, NL)
        # the turning grains: the angles' scaled derivatives, the last step's torque and this step's tangential sums,
        # the inertia (and dt^2 / 2I) and the held angles (turns: 0)
        ang0, ang1, ang2 = ti.Vector.zero(float, NR), ti.Vector.zero(float, NR), ti.Vector.zero(float, NR)
        ang3, ang4, ang5 = ti.Vector.zero(float, NR), ti.Vector.zero(float, NR), ti.Vector.zero(float, NR)
        tq, tx, ty, tqn = (ti.Vector.zero(float, NR), ti.Vector.zero(float, NR), ti.Vector.zero(float, NR),
                           ti.Vector.zero(float, NR))  # fmt: skip
        inertia, h2i, turns = ti.Vector.zero(float, NR), ti.Vector.zero(float, NR), ti.Vector.zero(float, NR)
        tcs = ti.Vector.zero(float, N_CONSTANTS * L if turning else 1)  # the laws' constants, [constant * L + lane]
        if ti.static(turning):
            for lane in range(L):
                for c in ti.static(range(N_CONSTANTS)):
                    tcs[c * L + lane] = rot.tc[bs[lane]][c]
        for i in range(N):
            for lane in range(L):
                b = bs[lane]
                q = i * L + lane
                r0x[q], r0y[q] = st.r[0, b, i].x, st.r[0, b, i].y
                r1x[q], r1y[q] = st.r[1, b, i].x, st.r[1, b, i].y
                r2x[q], r2y[q] = st.r[2, b, i].x, st.r[2, b, i].y
                if ti.static(gear):
                    r3x[q], r3y[q] = st.r[3, b, i].x, st.r[3, b, i].y
                    r4x[q], r4y[q] = st.r[4, b, i].x, st.r[4, b, i].y
                    r5x[q], r5y[q] = st.r[5, b, i].x, st.r[5, b, i].y
                fx[q], fy[q] = st.force[b, i].x, st.force[b, i].y
                mass[q], diam[q] = st.mass[b, i], st.diam[b, i]
                movable = free_axes(st, b, i)
                freex[q], freey[q] = movable.x, movable.y
                gt[q] = st.gtype[b, i]
                h2m[q] = half_dt2[lane] / mass[q]
                if ti.static(turning):
                    ang0[q], ang1[q], ang2[q] = rot.theta[0, b, i], rot.theta[1, b, i], rot.theta[2, b, i]
                    if ti.static(gear):
                        ang3[q], ang4[q], ang5[q] = rot.theta[3, b, i], rot.theta[4, b, i], rot.theta[5, b, i]
                    tq[q], inertia[q], turns[q] = rot.torque[b, i], rot.inertia[b, i], rot.turns[b, i]
                    h2i[q] = half_dt2[lane] / inertia[q]
        # k_ij b_i b_j of every pair, in the pair loop's order (a lane's types differ from another's)
        kbp = ti.Vector.zero(float, ti.static(N * N * lanes if law.binding else lanes))
        if ti.static(law.binding):
            for i in range(N):
                for j in range(i + 1, N):
                    for lane in range(L):
                        kbp[(i * N + j) * L + lane] = st.kbb[bs[lane], gt[i * L + lane], gt[j * L + lane]]

        k = ti.i64(0)
        while True:
            go = ti.Vector.zero(ti.i32, L)
            any_go = 0
            for lane in range(L):
                s_, k_, go_ = next_step(status[lane], steps[lane], cap[lane], k, n_steps)
                status[lane] = s_
                if go_:
                    go[lane] = 1
                    any_go = 1
            if any_go == 0:
                break
            k += 1
            # ---- predict (a lane that does not step keeps its state)
            for i in range(N):
                for lane in range(L):
                    q = i * L + lane
                    on = go[lane] != 0
                    a0, a1, a2, a3, a4, a5 = SCHEMES[scheme].predict(r0x[q], r1x[q], r2x[q], r3x[q], r4x[q], r5x[q])
                    _keep_unless(on, q, a0, a1, a2, a3, a4, a5, r0x, r1x, r2x, r3x, r4x, r5x, gear)
                    a0, a1, a2, a3, a4, a5 = SCHEMES[scheme].predict(r0y[q], r1y[q], r2y[q], r3y[q], r4y[q], r5y[q])
                    _keep_unless(on, q, a0, a1, a2, a3, a4, a5, r0y, r1y, r2y, r3y, r4y, r5y, gear)
                    nfx[q] = 0.0
                    nfy[q] = 0.0
                    if ti.static(turning):
                        c0_, c1_, c2_, c3_, c4_, c5_ = SCHEMES[scheme].predict(ang0[q], ang1[q], ang2[q], ang3[q],
                                                                               ang4[q], ang5[q])  # fmt: skip
                        _keep_unless(on, q, c0_, c1_, c2_, c3_, c4_, c5_, ang0, ang1, ang2, ang3, ang4, ang5, gear)
                        tx[q], ty[q], tqn[q] = 0.0, 0.0, 0.0
            # ---- forces: sums.pairs_once lane by lane, each pair once with its reaction, the same order.
            # Grain i's sums stay in accx / accy during its row of pairs, apart from nfx / nfy, so that
            # LLVM sees the lanes' stores as independent and packs the lane loops. A pair's contact
            # (two divides) and binding (one) are computed only where some lane has them: the lanes
            # of a batch of similar systems mostly agree, and the divider is what bounds a step.
            # the rates the tangential law takes: the velocities and spins, or the step's middle (PairLaw.middle_rate)
            m1x, m1y, angm = r1x, r1y, ang1
            if ti.static(turning and law.middle_rate):
                for q in range(NL):
                    m1x[q] = middle_rate(r1x[q], r2x[q], r3x[q], r4x[q], r5x[q])
                    m1y[q] = middle_rate(r1y[q], r2y[q], r3y[q], r4y[q], r5y[q])
                    angm[q] = middle_rate(ang1[q], ang2[q], ang3[q], ang4[q], ang5[q])
            accx, accy = ti.Vector.zero(float, L), ti.Vector.zero(float, L)
            atx, aty, atq = ti.Vector.zero(float, L), ti.Vector.zero(float, L), ti.Vector.zero(float, L)
            px, py, pd = ti.Vector.zero(float, L), ti.Vector.zero(float, L), ti.Vector.zero(float, L)
            for i in range(N):
                for lane in range(L):
                    accx[lane], accy[lane] = nfx[i * L + lane], nfy[i * L + lane]
                    if ti.static(turning):
                        atx[lane], aty[lane], atq[lane] = tx[i * L + lane], ty[i * L + lane], tqn[i * L + lane]
                for j in range(i + 1, N):
                    touching, binds = 0, 0
                    for lane in range(L):
                        qi, qj = i * L + lane, j * L + lane
                        rx = r0x[qi] - r0x[qj]
                        ry = r0y[qi] - r0y[qj]
                        dist = ti.sqrt(rx * rx + ry * ry + 0.0)  # Vector.norm(): sqrt(sum of squares + eps 0)
                        px[lane], py[lane], pd[lane] = rx, ry, dist
                        touching |= ti.cast(pair.touching(dist, pair.contact_distance(diam[qi], diam[qj])), ti.i32)
                        if ti.static(law.binding):
                            binds |= ti.cast(pair.binds(kbp[(i * N + j) * L + lane], dist, rc[lane]), ti.i32)
                    if ti.static(turning):  # (the pair's tangential terms first: they go to sums of their own)
                        if touching:
                            _tangential_lanes(rot, L, i, j, bs, go, px, py, pd, r1x, r1y, m1x, m1y, angm,
                                              diam, tcs, k_r, k_v, dt, inv_dt, atx, aty, atq, tx, ty, tqn,
                                              law)  # fmt: skip
                        else:
                            _apart_lanes(rot, L, i, j, bs, go)
                    if touching:
                        if binds:
                            _pair_lanes(st, L, i, j, N, bs, px, py, pd, kbp, rc, k_r, k_v, r1x, r1y, diam, inv_dt, accx,
                                        accy, nfx, nfy, True, ti.static(law.binding), law)  # fmt: skip
                        else:
                            _pair_lanes(st, L, i, j, N, bs, px, py, pd, kbp, rc, k_r, k_v, r1x, r1y, diam, inv_dt, accx,
                                        accy, nfx, nfy, True, False, law)  # fmt: skip
                    else:
                        if binds:
                            _pair_lanes(st, L, i, j, N, bs, px, py, pd, kbp, rc, k_r, k_v, r1x, r1y, diam, inv_dt, accx,
                                        accy, nfx, nfy, False, ti.static(law.binding), law)  # fmt: skip
                        else:
                            _pair_lanes(st, L, i, j, N, bs, px, py, pd, kbp, rc, k_r, k_v, r1x, r1y, diam, inv_dt, accx,
                                        accy, nfx, nfy, False, False, law)  # fmt: skip
                for lane in range(L):
                    nfx[i * L + lane], nfy[i * L + lane] = accx[lane], accy[lane]
                    if ti.static(turning):
                        tx[i * L + lane], ty[i * L + lane], tqn[i * L + lane] = atx[lane], aty[lane], atq[lane]
            if ti.static(turning):  # the tangential terms added to the normal sums as one sum, as the gather adds them
                for q in range(NL):
                    nfx[q] = nfx[q] + tx[q]
                    nfy[q] = nfy[q] + ty[q]
            # ---- correct, and the non-finite check (the last bad grain, as the scalar loop finds it)
            bad = ti.Vector([-1] * L)
            for i in range(N):
                for lane in range(L):
                    q = i * L + lane
                    on = go[lane] != 0
                    a0, a1, a2, a3, a4, a5 = SCHEMES[scheme].correct(
                        r0x[q], r1x[q], r2x[q], r3x[q], r4x[q], r5x[q], h2m[q], nfx[q], freex[q], c0[lane]
                    )
                    b0, b1, b2, b3, b4, b5 = SCHEMES[scheme].correct(
                        r0y[q], r1y[q], r2y[q], r3y[q], r4y[q], r5y[q], h2m[q], nfy[q], freey[q], c0[lane]
                    )
                    _keep_unless(on, q, a0, a1, a2, a3, a4, a5, r0x, r1x, r2x, r3x, r4x, r5x, gear)
                    _keep_unless(on, q, b0, b1, b2, b3, b4, b5, r0y, r1y, r2y, r3y, r4y, r5y, gear)
                    fx[q] = ti.select(on, nfx[q], fx[q])
                    fy[q] = ti.select(on, nfy[q], fy[q])
                    if ti.static(turning):  # (rotation.correct_angle's rule: I in place of m, turns as the free axes)
                        c0_, c1_, c2_, c3_, c4_, c5_ = SCHEMES[scheme].correct(ang0[q], ang1[q], ang2[q], ang3[q],
                                                                               ang4[q], ang5[q], h2i[q], tqn[q],
                                                                               turns[q], c0[lane])  # fmt: skip
                        _keep_unless(on, q, c0_, c1_, c2_, c3_, c4_, c5_, ang0, ang1, ang2, ang3, ang4, ang5, gear)
                        tq[q] = ti.select(on, tqn[q], tq[q])
                    nf = ti.math.isnan(a0) | ti.math.isinf(a0) | ti.math.isnan(b0) | ti.math.isinf(b0)
                    bad[lane] = ti.select(nf, i, bad[lane])
            any_due = 0
            due = ti.Vector.zero(ti.i32, L)
            for lane in range(L):
                if go[lane]:
                    steps[lane], status[lane], due_ = after_step(st, bs[lane], status[lane], steps[lane], bad[lane],
                                                                 check_every, cap[lane])  # fmt: skip
                    if due_:
                        due[lane] = 1
                        any_due = 1
            if any_due:
                # ---- the periodic check, lane by lane (checks.add_pair_check, add_quiet), judged per lane
                worst = ti.Vector.zero(float, L)
                worst_i = ti.Vector([-1] * L)
                res, ke, pe = ti.Vector.zero(float, L), ti.Vector.zero(float, L), ti.Vector.zero(float, L)
                for i in range(N):
                    for j in range(i + 1, N):
                        for lane in range(L):
                            qi, qj = i * L + lane, j * L + lane
                            reach = pair.contact_distance(diam[qi], diam[qj])
                            kb = 0.0
                            if ti.static(law.binding):
                                kb = kbp[(i * N + j) * L + lane]
                            dist = ti.Vector([r0x[qi] - r0x[qj], r0y[qi] - r0y[qj]]).norm()
                            pe[lane], worst[lane], worst_i[lane] = add_pair_check(
                                pe[lane], worst[lane], worst_i[lane], dist, reach, i, kb, rc[lane], k_r[lane],
                                st.pair_params[bs[lane]], law)  # fmt: skip
                    for lane in range(L):
                        q = i * L + lane
                        res[lane], ke[lane] = add_quiet(res[lane], ke[lane], ti.Vector([fx[q], fy[q]]),
                                                        ti.Vector([freex[q], freey[q]]), ti.Vector([r1x[q], r1y[q]]),
                                                        inv_dt[lane], mass[q])  # fmt: skip
                        if ti.static(turning):
                            b = bs[lane]
                            ke[lane], pe[lane], res[lane] = fold_turning(rot, b, i, N, inertia[q],
                                                                         ang1[q] * inv_dt[lane], tq[q], turns[q],
                                                                         diam[q], rot.tc[b], ke[lane], pe[lane],
                                                                         res[lane], law)  # fmt: skip
                for lane in range(L):
                    if due[lane]:
                        status[lane] = judge(st, bs[lane], status[lane], steps[lane], worst[lane], worst_i[lane],
                                             overlap_limit, settle, res[lane], ke[lane], pe[lane], 0.0, f_tol,
                                             ke_tol, guard, rise)  # fmt: skip

        # ---- store the group's systems (not the padding lanes)
        for lane in range(L):
            if used[lane]:
                b = bs[lane]
                for i in range(N):
                    q = i * L + lane
                    st.r[0, b, i] = ti.Vector([r0x[q], r0y[q]])
                    st.r[1, b, i] = ti.Vector([r1x[q], r1y[q]])
                    st.r[2, b, i] = ti.Vector([r2x[q], r2y[q]])
                    if ti.static(gear):
                        st.r[3, b, i] = ti.Vector([r3x[q], r3y[q]])
                        st.r[4, b, i] = ti.Vector([r4x[q], r4y[q]])
                        st.r[5, b, i] = ti.Vector([r5x[q], r5y[q]])
                    st.force[b, i] = ti.Vector([fx[q], fy[q]])
                    if ti.static(turning):
                        rot.torque[b, i] = tq[q]
                        rot.theta[0, b, i], rot.theta[1, b, i], rot.theta[2, b, i] = ang0[q], ang1[q], ang2[q]
                        if ti.static(gear):
                            rot.theta[3, b, i], rot.theta[4, b, i], rot.theta[5, b, i] = ang3[q], ang4[q], ang5[q]
                st.status[b] = status[lane]
                st.steps[b] = steps[lane]
