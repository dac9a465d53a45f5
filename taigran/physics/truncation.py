"""What a binding cutoff leaves out, and the cutoff's validation.

The binding force is cut, not shifted: it jumps by k_ij b_i b_j / rc^2 at rc = cutoff D. The
potential energy the engines report is the shifted one, -k b b (1 / r - 1 / rc) for r < rc, which
the cut force conserves (with cutoff = inf it is the uncut one).
"""

import math

import numpy as np

from ..errors import InputError
from ..model import Model
from .contact.normal import NORMAL_LAWS


def validate_cutoff(cutoff, field: str = "model.cutoff") -> float:
    """A cutoff in units of D: a number >= 1 (the contact distance); math.inf keeps every pair."""
    ok = isinstance(cutoff, (int, float)) and not isinstance(cutoff, bool) and not math.isnan(cutoff)
    if not ok or cutoff < 1.0:
        raise InputError(
            field, cutoff, "a number >= 1 (units of D: at least the contact distance), or inf for every pair"
        )
    return float(cutoff)


def truncation_report(model: Model, cutoff: float, size: float | None = None) -> dict:
    """What cutting the binding at ``cutoff`` (units of D) leaves out, against the contact forces.

    - ``tail_force_at_cutoff``: the largest pair's binding force k_ij b_i b_j / rc^2 where the
      cut drops it (the force jumps by this much at rc);
    - ``contact_force_typical``: the contact force that balances one such bond at contact,
      k b b / D^2, and ``typical_overlap`` the overlap at which the normal law pushes with it
      (k b b / (k_r D^2) for the paper's spring; MODEL.md: at rest the binding compresses the
      contacts by about k1 / k_r);
    - ``tail_over_contact``: their ratio, (D / rc)^2;
    - ``energy_shift_per_pair``: k b b / rc, the constant by which the reported (shifted)
      pair potential differs from the uncut one;
    - with ``size`` (a length, e.g. the block's width): for a grain on the flat free surface of
      a hexagonal block (number density 2 / (sqrt(3) D^2)), the continuum estimates of the
      normal binding pull it gets from grains between D and rc (``surface_pull_kept``,
      2 k b b rho ln(rc / D)) and from those between rc and ``size`` that the cut leaves out
      (``surface_pull_cut``, 2 k b b rho ln(size / rc)). In the bulk the cut tail cancels by
      symmetry; at a surface it does not, and with 1/r^2 in 2-D it grows like ln(size).
    """
    rc_units = validate_cutoff(cutoff, "cutoff")
    D = model.diameter
    rc = rc_units * D
    bb = np.asarray(model.b, dtype=float)
    kbb = float((model.k_table() * np.outer(bb, bb)).max())
    tail = kbb / rc**2 if math.isfinite(rc) else 0.0
    contact = kbb / D**2
    overlap = NORMAL_LAWS[model.normal].overlap_at(contact, model.normal_stiffness)
    out = {
        "cutoff": rc_units,
        "rc": rc,
        "kbb_max": kbb,
        "tail_force_at_cutoff": tail,
        "typical_overlap": overlap,
        "contact_force_typical": contact,
        "tail_over_contact": tail / contact if contact > 0 else (0.0 if tail == 0 else math.inf),
        "energy_shift_per_pair": kbb / rc if math.isfinite(rc) else 0.0,
        "convention": "force cut (jumps by tail_force_at_cutoff at rc), potential shifted to be continuous",
    }
    if size is not None:
        rho = 2.0 / (math.sqrt(3.0) * D**2)
        kept = 2.0 * kbb * rho * math.log(min(rc, max(size, D)) / D)
        cut = 2.0 * kbb * rho * math.log(size / rc) if math.isfinite(rc) and size > rc else 0.0
        out.update(
            size=float(size),
            surface_pull_kept=kept,
            surface_pull_cut=cut,
            surface_cut_fraction=cut / (kept + cut) if kept + cut > 0 else 0.0,
        )
    return out
