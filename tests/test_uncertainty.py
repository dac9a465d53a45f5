"""Issue 12: time averages with a batch-means error, Eq. 15 with an interval, and the end-force sampler."""

import dataclasses
import gc
import json

import numpy as np
import pytest

from taigran import analysis
from taigran.config import load_scene
from taigran.observers import Attached
from taigran.observers.sampling import EndForceSampler, window_start
from taigran.protocols import settle
from taigran.run import drive
from taigran.uncertainty import batch_means, fit_series, fit_with_interval

L0 = 4.330127
A0 = 2.5


def ar1(rng, n: int, phi: float, sd: float = 1.0) -> np.ndarray:
    """x_t = phi x_{t-1} + e_t, started in its stationary distribution."""
    e = rng.normal(0.0, sd, n)
    x = np.empty(n)
    x[0] = rng.normal(0.0, sd / np.sqrt(1 - phi * phi))
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    return x


def ar1_var_of_mean(n: int, phi: float, sd: float = 1.0) -> float:
    """Var(mean of n samples) = gamma0 / n^2 [n + 2 sum_k (n - k) phi^k], exactly."""
    g0 = sd * sd / (1 - phi * phi)
    k = np.arange(1, n)
    return g0 / n**2 * (n + 2 * np.sum((n - k) * phi**k))


@pytest.mark.parametrize("phi", [0.0, 0.9, -0.5])
def test_batch_means_error_matches_ar1_variance_of_the_mean(phi):
    n, seeds = 20_000, 40
    true = ar1_var_of_mean(n, phi)
    rng = np.random.default_rng(12)
    stats = [batch_means(ar1(rng, n, phi), 10) for _ in range(seeds)]
    se2 = np.mean([s.se**2 for s in stats])
    # each se^2 has 9 degrees of freedom (relative sd 0.47); 40 seeds: the average within 25%
    assert 0.75 < se2 / true < 1.3
    # the means scatter as the analytic variance says, and the errors cover them
    means = np.array([s.mean for s in stats])
    assert 0.6 < np.mean(means**2) / true < 1.5
    if phi > 0:  # a correlated series: the naive iid error would understate it several-fold
        naive = np.var(ar1(rng, n, phi)) / n
        assert true / naive > 10
        assert abs(np.mean([s.batch_corr for s in stats])) < 0.2  # batches far longer than tau ~ 10


def test_batch_means_drops_the_earliest_samples_and_handles_a_constant_series():
    x = np.r_[[100.0, 100.0, 100.0], np.ones(20)]
    s = batch_means(x, 5)
    assert s.n == 20 and s.mean == 1.0 and s.se == 0.0 and s.std == 0.0 and s.last == 1.0
    assert json.dumps(s.to_dict())


# misfit_p=None: the plain interval, 0.68 / 0.95; the default also scales the 1% of fits whose
# points miss the line, a little conservative (~0.72 / ~0.96)
@pytest.mark.parametrize(("misfit_p", "band68"), [(None, (0.60, 0.76)), (0.01, (0.62, 0.80))])
def test_interval_covers_the_true_slope_at_the_nominal_rate(misfit_p, band68):
    rng = np.random.default_rng(7)
    strains = np.array([-4e-4, -2e-4, 0.0])
    L = L0 * (1 + strains)
    sigma = np.array([1e-5, 2e-5, 4e-5])
    slope = 25.0
    true_Y1 = L0 / A0 * slope
    hit68 = hit95 = 0
    draws = 1000
    for _ in range(draws):
        F = 0.01 + slope * (L - L0) + rng.normal(0.0, sigma)
        fit = fit_with_interval(L, F, sigma, L0, A0, misfit_p=misfit_p)
        hit68 += fit.interval_68[0] <= true_Y1 <= fit.interval_68[1]
        hit95 += fit.interval_95[0] <= true_Y1 <= fit.interval_95[1]
    assert band68[0] <= hit68 / draws <= band68[1]
    assert 0.92 <= hit95 / draws <= 0.99


def test_a_line_that_misses_its_points_widens_the_interval_and_says_so():
    L = L0 * (1 + np.array([-4e-4, -2e-4, 0.0]))
    F = np.array([0.0, 0.02, 0.03])  # a kink: the slope halves at the middle point
    sigma = np.full(3, 1e-4)
    fit = fit_with_interval(L, F, sigma, L0, A0)
    plain = fit_with_interval(L, F, sigma, L0, A0, misfit_p=None)
    assert fit.note is not None and "not linear" in fit.note and plain.note is None
    assert fit.p_value < 0.01
    assert fit.slope == plain.slope == analysis.fit_modulus(L, F, L0, A0).slope
    assert fit.slope_se == pytest.approx(plain.slope_se * np.sqrt(fit.chi2))  # equal sigma: the Birge ratio


def test_a_noisy_flat_force_is_undetermined_not_a_huge_modulus():
    rng = np.random.default_rng(3)
    L = L0 * (1 + np.array([2e-4, 4e-4, 6e-4]))
    sigma = np.full(3, 2e-3)
    undetermined = 0
    for _ in range(20):
        F = 0.0626 + rng.normal(0.0, sigma)
        fit = fit_with_interval(L, F, sigma, L0, A0)
        if not fit.determined:
            undetermined += 1
            assert fit.Y1 is None and fit.Y1_slope is None
            assert "includes 0" in fit.reason
            assert fit.interval_95[0] < 0 < fit.interval_95[1]
            assert fit.eq15["Y1"] is not None  # Eq. 15 alone would print a number, often a huge one
            assert json.dumps(fit.to_dict())
    assert undetermined >= 17  # 95%: about 19 of 20


def test_a_clean_linear_force_gives_eq15s_modulus():
    L = L0 * (1 + np.array([-4e-4, -2e-4, 0.0]))
    F = 25.0 * (L - L0 * (1 - 6.1e-4))
    fit = fit_with_interval(L, F, np.full(3, 1e-9), L0, A0)
    assert fit.determined and fit.reason is None
    assert fit.Y1 == analysis.fit_modulus(L, F, L0, A0).Y1
    assert fit.Y1 == pytest.approx(L0 / A0 * 25.0, rel=1e-9)
    assert fit.interval_95[0] < fit.Y1 < fit.interval_95[1]
    # no errors at all: the plain slope, an interval of zero width
    exact = fit_with_interval(L, F, np.zeros(3), L0, A0)
    assert exact.determined and exact.interval_68[0] == exact.interval_68[1] == pytest.approx(exact.Y1_slope)
    # a force that does not vary with L at all
    flat = fit_with_interval(L, np.full(3, 0.06), np.zeros(3), L0, A0)
    assert not flat.determined and flat.Y1 is None


def test_fit_series_uses_the_mean_or_the_last_sample():
    rng = np.random.default_rng(5)
    L = L0 * (1 + np.array([-4e-4, -2e-4, 0.0]))
    series = [25.0 * (x - L0) + rng.normal(0, 1e-5, 100) for x in L]
    mean = fit_series(L, series, L0, A0, use="mean")
    last = fit_series(L, series, L0, A0, use="last")
    assert mean.eq15["n_points"] == 3
    assert last.eq15["Y1"] == analysis.fit_modulus(L, [s[-1] for s in series], L0, A0).Y1
    assert mean.slope_se < last.slope_se  # the mean's error is ~ sqrt(10)-fold smaller


def test_window_start():
    assert window_start(50_000, 100, 0.2) == 40_000
    assert window_start(1000, 30, 0.2) == 810


# ------------------------------------------------------------------ integration: a small engine
def _strip():
    scene = load_scene("strain")
    scene = dataclasses.replace(scene, protocol=dataclasses.replace(scene.protocol, strains=[-2e-4, 4e-4]))
    _, specs = settle.strain_systems(scene)
    return scene, specs


def _sampled(max_steps: int, sample: bool = True, **drive_kw):
    """The run's final positions and end force (F = (f_left - f_right) / 2), and its sampler. The engine
    is dropped before returning: the next engine of this shape then takes its fields and compiled kernels
    (engine.state.acquire_state) instead of compiling its own (seconds on a cold cache)."""
    scene, specs = _strip()
    sim = settle.make_engine(scene, specs, scene.protocol.paper_dt)
    sampler = EndForceSampler(max_steps, interval=50, fraction=0.2) if sample else None
    drive(sim, max_steps, None, [sampler.attached()] if sample else None, raise_on_diverge=False, **drive_kw)
    d = sim.diagnostics()
    final = sim.positions(), (d.f_left - d.f_right) / 2
    del sim, d
    gc.collect()
    return final, sampler


def test_sampler_records_at_exact_steps_whatever_the_chunking():
    max_steps = 1000
    (ref_x, ref_F), ref = _sampled(max_steps)
    expected = np.arange(800, 1001, 50)
    assert ref.B == 2
    for b in range(2):
        np.testing.assert_array_equal(ref.steps(b), expected)
        assert np.all(np.isfinite(ref.F(b)))
    # the last sample is the final state's F, as settle._measure computes it
    np.testing.assert_array_equal([ref.F(b)[-1] for b in range(2)], ref_F)
    for kw in ({"chunk": 7}, {"target_seconds": 1e-5}, {"chunk": 333}):
        _, other = _sampled(max_steps, **kw)
        for b in range(2):
            np.testing.assert_array_equal(other.steps(b), ref.steps(b))
            np.testing.assert_array_equal(other.f_left(b), ref.f_left(b))
            np.testing.assert_array_equal(other.f_right(b), ref.f_right(b))
    # sampling does not perturb the run: the same 1000 steps with no observer
    (bare_x, _), _ = _sampled(max_steps, sample=False)
    np.testing.assert_array_equal(bare_x, ref_x)
    stats = ref.stats(5)
    assert all(s is not None and s.n == 5 for s in stats)
    assert json.dumps(ref.to_dict())


def test_sampler_caps_chunks_only_inside_its_window():
    # Before the window (steps 800..1000) the chunks are as long as without the sampler; inside it
    # every chunk ends on a multiple of the interval, and the window's start is a boundary.
    scene, specs = _strip()
    sim = settle.make_engine(scene, specs, scene.protocol.paper_dt)
    sampler = EndForceSampler(1000, interval=50, fraction=0.2)
    ends = []
    drive(sim, 1000, None, [sampler.attached(), Attached(lambda s, p: ends.append(p.step), 0)],
          raise_on_diverge=False)  # fmt: skip
    ends = ends[1:]  # the first call is before the first chunk
    steps = np.diff([0, *ends])
    assert 800 in ends and steps[np.array(ends) <= 800].max() > 50
    assert all(e % 50 == 0 for e in ends if e > 800) and sampler.steps(0)[0] == 800
