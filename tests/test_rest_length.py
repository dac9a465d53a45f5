"""Rest lengths L*, strain windows relative to them, kink flags and the F_right reading of Y1."""

import numpy as np
import pytest

import taigran
from taigran.analysis import window_regime
from taigran.config import load_scene
from taigran.errors import InputError
from taigran.protocols import rest

FAST = {"protocol.settle": "fire"}


def run(overrides):
    return taigran.run_scene("strain", {**FAST, **overrides}, write=False).result


@pytest.fixture(scope="module")
def free_and_root():
    scene = load_scene("strain", FAST)  # the all-adhesive 15-grain strip
    free = rest.settle_free(scene)
    return free, rest.rest_length_by_root(scene, guess=free.L_star)


def test_free_rest_length_against_the_root_of_settled_f_of_l(free_and_root):
    free, root = free_and_root
    assert free.converged.all() and free.residual.max() < 1e-7
    assert abs(free.F_left[0]) < 1e-7 and abs(free.F_right[0]) < 1e-7  # nothing holds the free ends
    # The binding pulls the strip ~6e-4 shorter than the lattice (measured -6.232e-4 free, -6.112e-4 root).
    assert -7e-4 < free.relative[0] < -5e-4
    assert root.converged.all() and root.last_move[0] < 1e-7 * root.L_root[0]
    F = root.F_pair[0]
    assert F[0] < 0 < F[1] and root.contacts_pair[0, 0] == root.contacts_pair[0, 1] == 29  # one branch, bracketed
    # The last pair is L (1 -/+ 1e-7) about the previous round's root: |F| ~ slope x 4e-7 ~ 1e-5 at each,
    # equal and opposite (measured sum 1.8e-10): the root lies midway, to ~1e-9 relative.
    assert abs(F[0] + F[1]) < 1e-8 and np.abs(F).max() < 3e-5
    # Measured: (L_free - L_root) / L_root = -1.20e-5. The two states differ: free, the middle grain of
    # the left end column settles 2.6e-4 D off its neighbours' x; held, the column shares one x and only
    # its total force vanishes. So they agree to 2e-5 relative, and to within that spread.
    rel = (free.L_star[0] - root.L_root[0]) / root.L_root[0]
    assert abs(rel) < 2e-5
    assert abs(free.L_star[0] - root.L_root[0]) < free.end_spread[0]
    assert 1e-4 < free.end_spread[0] < 5e-4


def test_rest_origin_windows_have_the_sign_of_each_side_of_rest():
    r = run({"protocol.strain_origin": "rest", "protocol.rest_method": "root", "protocol.strains": [-1e-4, 0.0, 1e-4]})
    fit = r.fits[0]
    assert r.strain_origin == "rest" and fit["strain_origin"] == "rest" and fit["rest_method"] == "root"
    L_star = fit["L_star"]
    np.testing.assert_allclose(r.L, [L_star * (1 + e) for e in (-1e-4, 0.0, 1e-4)], rtol=1e-15)
    assert r.F[0] < 0 < r.F[2]  # compressed below L*, stretched above
    assert abs(r.F[1]) < 1e-6  # F(L*) = 0 to the settle tolerance (slope ~25: |F| at +-1e-4 is ~1e-2)
    assert abs(r.F[0]) > 5e-3 and abs(r.F[2]) > 5e-3
    assert fit["regime"] == "contact" and not fit["crosses_kink"] and fit["contacts"] == [29, 29, 29]
    assert not any("kink" in n for n in r.notes)


def test_free_rest_length_leaves_a_small_force_at_zero_strain():
    r = run({"protocol.strain_origin": "rest", "protocol.strains": [-1e-4, 0.0, 1e-4]})
    fit = r.fits[0]
    assert fit["rest_method"] == "free" and "L_free" not in fit
    # L*_free is 1.2e-5 short of the held root: F(e = 0) ~ -slope * 1.2e-5 L0 ~ -1.3e-3.
    assert r.F[0] < r.F[1] < 0 < r.F[2] and abs(r.F[1]) < 3e-3


def test_a_window_across_the_contact_opening_is_flagged():
    # From rest, the contacts hold up to e ~ +5.6e-4 (lattice s ~ -5e-5); at +8e-4 four have opened.
    r = run({"protocol.strain_origin": "rest", "protocol.strains": [2e-4, 4e-4, 6e-4, 8e-4]})
    fit = r.fits[0]
    assert fit["crosses_kink"] and fit["regime"].startswith("crosses a kink (contacts 29 -> 25")
    assert any("crosses a kink" in n for n in r.notes) and "regime: crosses a kink" in r.summary()


def test_gap_window_and_the_f_right_reading():
    r = run({"protocol.strain_origin": "rest", "protocol.strains": [8e-4, 9e-4, 1e-3]})
    fit = r.fits[0]
    assert fit["regime"] == "gap" and not fit["crosses_kink"] and max(fit["contacts"]) < fit["lattice_bonds"]
    # Beyond the kink the tension falls slowly as L grows: Y1 (tension) < 0, Y1 on F_right > 0.
    assert fit["Y1"] < 0 < fit["Y1_right"]
    # F_right = -F at equilibrium; on this flat branch (F changes by ~1.5e-5 across the window) the settle
    # tolerance's 1e-7 residual moves each slope by ~0.5% (measured 0.44%).
    assert fit["Y1_right"] == pytest.approx(-fit["Y1"], rel=1e-2)
    np.testing.assert_allclose(r.F_right, -np.array(r.F), atol=1e-6)


def test_lattice_origin_fits_also_carry_the_regime_and_f_right():
    # inside the contact branch of the lattice strains
    r = run({"protocol.strain_origin": "lattice", "protocol.strains": [-3e-4, -2e-4, -1e-4]})
    fit = r.fits[0]
    assert "L_star" not in fit and r.strain_origin == "lattice"
    assert fit["regime"] == "contact" and fit["Y1"] > 0 > fit["Y1_right"]
    assert fit["Y1_right"] == pytest.approx(-fit["Y1"], rel=1e-4)


def test_window_regime_on_synthetic_lines():
    L = np.array([1.0, 2.0, 3.0, 4.0])
    one = window_regime(L, 2 * L, [5, 5, 5, 5], 5, 0.1)
    assert one["regime"] == "contact" and not one["crosses_kink"] and one["slope_change"] == 0
    kink = window_regime(L, np.minimum(2 * L, 5.0), None, 5, 0.1)  # slope 2, 2, then 1
    assert kink["crosses_kink"] and "slope" in kink["regime"]
    assert window_regime(L, 2 * L, [4, 4, 4, 4], 5, 0.1)["regime"] == "gap"
    assert window_regime(L[::-1], 2 * L[::-1], [5, 5, 4, 4], 5, 0.1)["regime"] == "crosses a kink (contacts 4 -> 5)"


@pytest.mark.parametrize("key,value", [("strain_origin", "zero"), ("rest_method", "x"), ("kink_tol", 0.0)])
def test_new_keys_are_validated(key, value):
    with pytest.raises(InputError, match=key):
        load_scene("strain", {f"protocol.{key}": value})


def test_a_root_the_secant_did_not_pin_down_is_not_converged():
    """Equal tensions (a flat F(L)), a last step beyond the pair, or a pair across a kink: not a rest length."""
    ok = dict(L0=4.33, L_pair=np.array([[0.999, 1.001]]), F_pair=np.array([[-1.0, 1.0]]), rounds=2)
    good = rest.RootResult(np.array([1.0]), contacts_pair=np.array([[29, 29]]), last_move=np.array([5e-4]), **ok)
    assert good.converged.tolist() == [True]
    far = rest.RootResult(np.array([1.0]), contacts_pair=None, last_move=np.array([2e-3]), **ok)
    kink = rest.RootResult(np.array([1.0]), contacts_pair=np.array([[29, 28]]), last_move=np.array([0.0]), **ok)
    flat = dict(ok, F_pair=np.array([[1.0, 1.0]]))
    stalled = rest.RootResult(np.array([np.nan]), contacts_pair=None, last_move=np.array([np.nan]), **flat)
    assert [r.converged[0] for r in (far, kink, stalled)] == [False, False, False]
