import warnings

import float_bounds_extra as fx
import numpy as np
import pytest
from float_bounds import U64, assert_within, gamma

from dkmp.errors import ConvergenceWarning, InputError
from dkmp.model.promp import NormalizedGaussianBasis, ProMP, phase_from_time, resample

#: Fits stopped on purpose at max_iter warn that they did not converge.
fixed_iterations = pytest.mark.filterwarnings("ignore::dkmp.errors.ConvergenceWarning")


def _sampled_demos(rng, n_demos=150, noise=0.001):
    """Demonstrations drawn from a known, smooth weight distribution (retraction-like: 5 cm
    movements, centimetre spread), with varying lengths and sampling times."""
    promp = ProMP()
    k, n = promp.n_weights, promp.n_basis
    s = np.linspace(0, 1, n)
    mean = np.concatenate([0.03 * s, 0.05 * s, 0.04 * np.sin(np.pi * s / 1.5)])
    modes = np.stack(
        [
            np.concatenate([s * a, s**2 * b, np.sin(np.pi * s) * c])
            for a, b, c in rng.normal(0, 0.01, (5, 3))
        ],
        axis=1,
    )
    cov = modes @ modes.T + (0.002**2) * np.eye(k)
    weights = rng.multivariate_normal(mean, cov, size=n_demos)
    trajs, times = [], []
    for w in weights:
        t_len = int(rng.integers(50, 130))
        t = np.cumsum(rng.uniform(0.01, 0.05, t_len))
        z = (t - t[0]) / (t[-1] - t[0])
        trajs.append(promp.trajectory(w, z) + rng.normal(0, noise, (t_len, 3)))
        times.append(t)
    return mean, cov, weights, trajs, times


def test_basis_is_normalized_and_smooth():
    basis = NormalizedGaussianBasis(10)
    z = np.linspace(-0.2, 1.2, 301)
    phi = basis(z)
    assert phi.shape == (301, 10)
    # Each φ_i one division by a sum of 10 (γ_9), summed again here (γ_9): within γ_19 of 1.
    np.testing.assert_allclose(phi.sum(axis=1), 1.0, rtol=0, atol=gamma(19, U64))
    assert np.argmax(basis(np.array([0.0]))[0]) == 0
    assert np.argmax(basis(np.array([1.0]))[0]) == 9
    assert NormalizedGaussianBasis(10, width=0.05).h == 0.05
    with pytest.raises(InputError, match="n_basis"):
        NormalizedGaussianBasis(1)
    with pytest.raises(InputError, match="width"):
        NormalizedGaussianBasis(10, width=-1.0)


@fixed_iterations
def test_em_likelihood_is_monotone_and_recovers_distribution():
    rng = np.random.default_rng(0)
    mean, cov, weights, trajs, times = _sampled_demos(rng)
    trajs_before = [t.copy() for t in trajs]
    promp = ProMP(max_iter=60, tol=0.0).fit(trajs, times)
    assert promp.n_iter_ == 60
    assert np.all(np.diff(promp.objective_) >= -1e-8 * np.abs(promp.objective_[1:]))
    assert promp.objective_[-1] > promp.objective_[0] + 100  # it did improve substantially
    # Compare in trajectory space, where the weights are identified: the mean movement within
    # 1 mm of, and the spread within 20 % of, that of the sampled true weights.
    z = np.linspace(0, 1, 25)
    truth = ProMP()
    truth.mean_, truth.cov_ = weights.mean(axis=0), np.cov(weights.T)
    est_mean = promp.distribution.mean_trajectory(z)
    assert np.abs(est_mean - truth.distribution.mean_trajectory(z)).max() < 1e-3
    est_std = np.sqrt(np.diagonal(promp.distribution.covariance_trajectory(z), 0, 1, 2))
    true_std = np.sqrt(np.diagonal(truth.distribution.covariance_trajectory(z), 0, 1, 2))
    np.testing.assert_allclose(est_std, true_std, rtol=0.2)
    assert np.sqrt(promp.noise_var_) == pytest.approx(0.001, rel=0.1)
    for a, b in zip(trajs, trajs_before):
        np.testing.assert_array_equal(a, b)


def test_em_is_better_conditioned_with_prior():
    rng = np.random.default_rng(1)
    *_, trajs, times = _sampled_demos(rng, n_demos=40)
    promp = ProMP().fit(trajs, times)
    assert np.linalg.cond(promp.cov_) < 1e8
    assert np.all(np.linalg.eigvalsh(promp.cov_) > 0)


def test_conditioning_hits_points_batched():
    rng = np.random.default_rng(2)
    *_, trajs, times = _sampled_demos(rng, n_demos=60)
    promp = ProMP().fit(trajs, times)
    starts = rng.normal(0, 0.05, (7, 3))
    ends = starts + rng.normal(0, 0.05, (7, 3))
    values = np.stack([starts, ends], axis=1)
    values_before = values.copy()
    dist = promp.condition([0.0, 1.0], values, 1e-10)
    z = np.linspace(0, 1, 50)
    traj = dist.mean_trajectory(z)
    assert traj.shape == (7, 50, 3)
    # Conditioned with a standard deviation of 0.01 mm: hits within three of them.
    np.testing.assert_allclose(traj[:, 0], starts, atol=3e-5)
    np.testing.assert_allclose(traj[:, -1], ends, atol=3e-5)
    np.testing.assert_array_equal(values, values_before)
    band = dist.covariance_trajectory(z)
    assert band.shape == (50, 3, 3)
    assert band[0].trace() < 1e-9 and band[25].trace() > band[0].trace()
    # Batched equals one by one: the same gain (the same solve), the products in other BLAS
    # shapes; rounding apart (tests/float_bounds_extra.py).
    cond = promp.conditioner([0.0, 1.0], 1e-10)
    for i in (0, 6):
        single = promp.condition([0.0, 1.0], values[i], 1e-10).mean_trajectory(z)
        tol = fx.conditioner_mean_slack(cond, values[i][None], z)[0]
        assert_within(single, traj[i], tol, "one case and the batch")
    # Via point and per-sample covariances.
    via = promp.condition(
        [0.0, 0.5, 1.0],
        np.concatenate([values[:, :1], values[:, 1:] * 0.5, values[:, 1:]], axis=1),
        1e-10,
    )
    np.testing.assert_allclose(
        via.mean_trajectory(np.array([0.5]))[:, 0], values[:, 1] * 0.5, atol=3e-5
    )
    # Per-sample covariances equal to the scalar one: the same S and the same solve per case
    # (numpy's batched solve runs LAPACK on each matrix), the gain applied by einsum instead
    # of a matrix product: rounding apart.
    covs = np.broadcast_to(1e-10 * np.eye(3), (7, 2, 3, 3))
    tol = fx.conditioner_weight_slack(cond, values)
    assert_within(promp.condition([0, 1], values, covs).mean, dist.mean, tol, "covariances")
    # A loose end covariance lets the trajectory stay nearer to the prior.
    loose = promp.condition([1.0], ends[:, None] + 1.0, 1e2).mean_trajectory(np.array([1.0]))
    prior_end = promp.distribution.mean_trajectory(np.array([1.0]))
    assert np.abs(loose[:, 0] - prior_end[0]).max() < 0.01


def test_sampling_matches_covariance():
    rng = np.random.default_rng(3)
    *_, trajs, times = _sampled_demos(rng, n_demos=60)
    promp = ProMP().fit(trajs, times)
    w = promp.distribution.sample(4000, random_state=0)
    emp = np.cov(w.T)
    assert np.linalg.norm(emp - promp.cov_) / np.linalg.norm(promp.cov_) < 0.1
    a = promp.distribution.sample_trajectories(np.linspace(0, 1, 5), 3, random_state=1)
    b = promp.distribution.sample_trajectories(np.linspace(0, 1, 5), 3, random_state=1)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (3, 5, 3)


def test_state_roundtrip():
    rng = np.random.default_rng(4)
    *_, trajs, times = _sampled_demos(rng, n_demos=20)
    promp = ProMP(n_basis=8, width=0.1).fit(trajs, times)
    again = ProMP.from_state(promp.get_params(), promp.get_state())
    z = np.linspace(0, 1, 9)
    np.testing.assert_array_equal(
        again.distribution.mean_trajectory(z), promp.distribution.mean_trajectory(z)
    )


def test_bad_inputs():
    promp = ProMP()
    with pytest.raises(InputError, match="not fitted"):
        promp.condition([0.0], np.zeros((1, 3)), 1e-6)
    with pytest.raises(InputError, match=r"trajectories\[1\]"):
        promp.fit([np.zeros((10, 3)), np.zeros((10, 2))])
    with pytest.raises(InputError, match=r"times\[0\]"):
        promp.fit([np.zeros((10, 3)), np.zeros((10, 3))], [np.arange(9.0), np.arange(10.0)])
    with pytest.raises(InputError, match="strictly increasing"):
        phase_from_time(np.array([0.0, 1.0, 1.0]))
    with pytest.raises(InputError, match="prior_weight_scale"):
        ProMP(prior_weight_scale=0.0)


def test_resample_linear():
    t = np.array([0.0, 1.0, 3.0])
    y = np.array([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]])
    # Interpolation of numbers ≤ 3: a few roundings (~1e-15); the default rtol=1e-7 is far
    # above, and 0 at the first phase is exact.
    np.testing.assert_allclose(resample(t, y, 4)[:, 0], [0.0, 1.0, 2.0, 3.0])


def test_trajectory_map_equals_conditioning():
    rng = np.random.default_rng(5)
    *_, trajs, times = _sampled_demos(rng, n_demos=30)
    promp = ProMP().fit(trajs, times)
    cond = promp.conditioner([0.0, 1.0], np.stack([1e-8 * np.eye(3), 1e-6 * np.eye(3)]))
    z = np.linspace(0, 1, 13)
    offset, gain = cond.trajectory_map(z)
    values = rng.normal(0, 0.05, (4, 2, 3))
    via_map = (values.reshape(4, -1) @ gain + offset).reshape(4, 13, 3)
    # Two float64 evaluations of one affine map (tests/float_bounds_extra.py).
    tol = fx.conditioner_mean_slack(cond, values, z)
    assert_within(via_map, cond(values).mean_trajectory(z), tol, "the map and conditioning")


def _grouped_demos(rng):
    """Six demonstrations, three of which share one sampling: the grouped path."""
    *_, trajs, times = _sampled_demos(rng, n_demos=6)
    shared = np.linspace(0.0, 2.0, 40)
    promp0 = ProMP()
    for i in range(3):
        trajs[i] = promp0.trajectory(rng.normal(0, 0.03, 30), np.linspace(0, 1, 40))
        times[i] = shared
    return trajs, times


@fixed_iterations
@pytest.mark.parametrize("which", ["grouped", "whitened"])
def test_em_objective_equals_brute_force_log_posterior(which):
    """The EM objective equals the dense log-density plus the log priors, on the grouped path
    (Woodbury form) and on the whitened one (one sampling).

    ``objective_[m]`` of a fit with ``max_iter=m + 1`` is evaluated at the parameters that a fit
    with ``max_iter=m`` returns, so the two fits give parameters and objective to compare.  The
    priors come from scipy (inverse-Wishart, inverse-gamma) with the effective hyperparameters
    of the fit; the objective omits their normalising constants, so differences between
    iterates are compared."""
    from scipy.stats import invgamma, invwishart, multivariate_normal

    rng = np.random.default_rng(6)
    if which == "grouped":
        trajs, times = _grouped_demos(rng)
    else:
        trajs, times = _one_sampling_demos(rng, 5, t_len=30)
    recorded, brute, rounding = [], [], []
    # Plain EM, so that a fit with max_iter=m + 1 records the objective at the m-th iterate.
    fits = [ProMP(max_iter=m, tol=0.0, acceleration=None).fit(trajs, times) for m in (1, 3)]
    if which == "whitened":
        # SQUAREM records the objective at the parameters it returns.
        fits.append(ProMP().fit(trajs, times))
    for params in fits:
        assert (params.n_groups_ > 1) == (which == "grouped")
        if params.acceleration is None:
            again = ProMP(max_iter=params.n_iter_ + 1, tol=0.0, acceleration=None)
            recorded.append(again.fit(trajs, times).objective_[params.n_iter_])
        else:
            recorded.append(params.objective_[-1])
        k = params.n_weights
        loglik, error = 0.0, 0.0
        for y, t in zip(trajs, times):
            psi = np.kron(np.eye(3), params.basis(phase_from_time(t)))  # (3T, K), dim-major
            cov = psi @ params.cov_ @ psi.T + params.noise_var_ * np.eye(psi.shape[0])
            loglik += multivariate_normal(psi @ params.mean_, cov).logpdf(y.T.reshape(-1))
            r = y.T.reshape(-1) - psi @ params.mean_
            error += fx.spd_rounding(cov, 0.5, 0.5 * r @ np.linalg.solve(cov, r))
        dof = params.prior_dof
        psi0 = params.prior_weight_var_ * (dof + k + 1) * np.eye(k)
        prior_cov = invwishart(df=dof, scale=psi0)
        a0 = 0.5 * params.prior_noise_count
        prior_noise = invgamma(a0, scale=a0 * params.prior_noise_var_)
        brute.append(loglik + prior_cov.logpdf(params.cov_) + prior_noise.logpdf(params.noise_var_))
        trace = np.trace(np.linalg.solve(params.cov_, psi0))
        error += fx.spd_rounding(params.cov_, 0.5 * (dof + k + 1), 0.5 * trace)
        # The EM objective's own rounding: the drift estimate of one step, of its size.
        error += fx.em_drift(params, [phase_from_time(t) for t in times], 1) * (
            abs(recorded[-1]) + 10 * sum(y.size for y in trajs)
        )
        rounding.append(error)
    for i in range(1, len(fits)):
        # Rounding only: the dense log-densities (scipy's eigendecompositions of (3T, 3T)
        # covariances) and the closed form differ by at most the sum of their bounds, and of
        # the sums of their terms (|objective| ~ 2e4); far above what happens (~1e-11), while
        # a wrong term of the objective is off by ≥ 1e-2.
        sizes = abs(brute[i]) + abs(brute[0]) + abs(recorded[i]) + abs(recorded[0])
        tol = rounding[i] + rounding[0] + 64 * U64 * sizes
        assert recorded[i] - recorded[0] == pytest.approx(brute[i] - brute[0], rel=0, abs=tol)
        assert recorded[i] > recorded[0]


def test_save_load_promp_without_pickle(tmp_path):
    from dkmp.errors import ModelFileError
    from dkmp.model.persist import load_promp, save_promp

    rng = np.random.default_rng(7)
    *_, trajs, times = _sampled_demos(rng, n_demos=20)
    promp = ProMP(n_basis=7).fit(trajs, times)
    save_promp(promp, tmp_path / "p")
    again = load_promp(tmp_path / "p")
    z = np.linspace(0, 1, 11)
    np.testing.assert_array_equal(
        again.distribution.mean_trajectory(z), promp.distribution.mean_trajectory(z)
    )
    assert again.noise_var_ == promp.noise_var_ and again.n_basis == 7
    (tmp_path / "p" / "weights.safetensors").write_bytes(b"\0" * 10)
    with pytest.raises(ModelFileError, match="truncated"):
        load_promp(tmp_path / "p")


def test_fit_is_scale_free_and_translation_equivariant():
    """Millimetres give the same fit as metres, scaled (the units trap of absolute priors)."""
    rng = np.random.default_rng(8)
    *_, trajs, times = _sampled_demos(rng, n_demos=40)
    metres = ProMP().fit(trajs, times)
    s = 1000.0
    mm = ProMP().fit([s * y for y in trajs], times)
    z = np.linspace(0, 1, 30)
    # EM sees the same centred and scaled data up to a few roundings: the fits drift apart by
    # rounding only (tests/float_bounds_extra.py: some 1e-10 of the parameters' size for
    # these 13 steps), in absolute terms for entries near zero; 1e-6 of each number leaves a
    # wide margin elsewhere, and an absolute prior (the units trap) is off by O(1).
    drift = fx.em_drift(metres, [phase_from_time(t) for t in times])
    traj = metres.distribution.mean_trajectory(z)
    np.testing.assert_allclose(
        mm.distribution.mean_trajectory(z),
        s * traj,
        rtol=1e-6,
        atol=2 * drift * s * np.abs(traj).max(),
    )
    cov_tol = drift * s**2 * np.abs(metres.cov_).max()
    np.testing.assert_allclose(mm.cov_, s**2 * metres.cov_, rtol=1e-6, atol=cov_tol)
    assert mm.noise_var_ == pytest.approx(s**2 * metres.noise_var_, rel=1e-6)
    # The data's variance: sums of ~4000 squares (γ_4000 ≈ 4e-13 of them, a few times its
    # size) apart; the default rel=1e-6 is far above.
    assert mm.n_iter_ == metres.n_iter_ and mm.data_var_ == pytest.approx(s**2 * metres.data_var_)
    shift = np.array([0.3, -0.2, 0.5])
    moved = ProMP().fit([y + shift for y in trajs], times)
    # Moved by 0.5 m, the centred data differ by roundings of 0.5 m (1e-16 m) and the fits by
    # their drift, of the movement's size (|mean − centre| < 2 |mean| of the unmoved fit):
    # some 1e-11 m, below the 1e-9 m here.
    assert 2 * drift * np.abs(traj).max() < 1e-9
    np.testing.assert_allclose(moved.distribution.mean_trajectory(z), traj + shift, atol=1e-9)
    np.testing.assert_allclose(moved.cov_, metres.cov_, rtol=1e-6, atol=cov_tol / s**2)


def test_phases_grouped_within_tolerance():
    """Equally spaced demonstrations of different durations share one sampling."""
    rng = np.random.default_rng(9)
    promp = ProMP(n_dims=2)
    trajs, times = [], []
    for duration in rng.uniform(1.0, 7.0, 6):
        t = np.linspace(0.0, duration, 100)  # phases equal to rounding (~1e-16)
        trajs.append(promp.trajectory(rng.normal(0, 0.02, 20), np.linspace(0, 1, 100)))
        times.append(t)
    assert len({phase_from_time(t).tobytes() for t in times}) > 1  # not equal byte for byte
    fitted = ProMP(n_dims=2).fit(trajs, times)
    assert fitted.n_groups_ == 1
    # Genuinely different samplings stay apart; the fit does not depend on the grouping.
    times[0] = np.cumsum(rng.uniform(0.5, 1.5, 100))
    apart = ProMP(n_dims=2).fit(trajs, times)
    assert apart.n_groups_ == 2
    exact = ProMP(n_dims=2).fit(trajs, [np.linspace(0, 1, 100)] * 6)
    # Phases equal to rounding: the two fits drift apart by rounding only (one more step's
    # worth for the basis at phases a few roundings apart).
    tol = fx.em_drift(exact, None, exact.n_iter_ + 1) * np.abs(exact.mean_).max()
    np.testing.assert_allclose(fitted.mean_, exact.mean_, rtol=0, atol=tol)


def test_array_input_equals_list_input():
    rng = np.random.default_rng(10)
    promp = ProMP()
    ys = np.stack(
        [promp.trajectory(rng.normal(0, 0.03, 30), np.linspace(0, 1, 50)) for _ in range(8)]
    )
    ts = np.tile(np.linspace(0, 2, 50), (8, 1))
    a = ProMP().fit(ys, ts)
    b = ProMP().fit(list(ys), list(ts))
    np.testing.assert_array_equal(a.mean_, b.mean_)
    np.testing.assert_array_equal(a.cov_, b.cov_)


def test_convergence_is_recorded_and_warned():
    rng = np.random.default_rng(11)
    *_, trajs, times = _sampled_demos(rng, n_demos=30)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a converged fit warns about nothing
        done = ProMP().fit(trajs, times)
    assert done.converged_ and 1 < done.n_iter_ < done.max_iter
    assert 0 <= done.final_change_ < done.tol
    with pytest.warns(ConvergenceWarning, match="max_iter=2"):
        short = ProMP(max_iter=2).fit(trajs, times)
    assert not short.converged_ and short.n_iter_ == 2 and short.final_change_ > short.tol


def test_resampled_fit_is_close_to_exact_times():
    """``n_phases`` fits one common sampling; for densely sampled demonstrations of unequal
    length its mean movement stays within 0.1 mm of the fit on the exact times."""
    rng = np.random.default_rng(12)
    *_, trajs, times = _sampled_demos(rng, n_demos=60, noise=0.0005)
    exact = ProMP().fit(trajs, times)
    fast = ProMP().fit(trajs, times, n_phases=100)
    assert fast.n_groups_ == 1 and exact.n_groups_ == 60
    z = np.linspace(0, 1, 100)
    diff = fast.distribution.mean_trajectory(z) - exact.distribution.mean_trajectory(z)
    assert np.abs(diff).max() < 1e-4
    with pytest.raises(InputError, match="n_phases"):
        ProMP().fit(trajs, times, n_phases=1)


def _one_sampling_demos(rng, n_demos, t_len=60, n_dims=3):
    promp = ProMP(n_dims=n_dims)
    z = np.linspace(0, 1, t_len)
    base = rng.normal(0, 0.03, promp.n_weights)
    trajs = [
        promp.trajectory(base + rng.normal(0, 0.01, promp.n_weights), z)
        + rng.normal(0, 1e-3, (t_len, n_dims))
        for _ in range(n_demos)
    ]
    return trajs, [np.linspace(0.0, d, t_len) for d in rng.uniform(1.0, 4.0, n_demos)]


@pytest.mark.parametrize(("n_demos", "n_dims", "max_iter"), [(6, 2, 100), (40, 3, 100), (5, 3, 3)])
@pytest.mark.filterwarnings("ignore::dkmp.errors.ConvergenceWarning")
def test_whitened_em_equals_grouped_em(monkeypatch, n_demos, n_dims, max_iter):
    """One sampling takes the whitened EM path; without acceleration its iterates are those of
    the general, grouped path (forced here by refusing the whitening) to rounding."""
    import dkmp.model.promp.em as em_module

    rng = np.random.default_rng(20 + n_demos)
    trajs, times = _one_sampling_demos(rng, n_demos, n_dims=n_dims)
    fast = ProMP(n_dims=n_dims, max_iter=max_iter, acceleration=None).fit(trajs, times)
    assert fast.n_groups_ == 1
    calls = []
    real = em_module._em_grouped
    monkeypatch.setattr(em_module, "_whitening", lambda gram: None)
    monkeypatch.setattr(em_module, "_em_grouped", lambda *a: calls.append(1) or real(*a))
    general = ProMP(n_dims=n_dims, max_iter=max_iter).fit(trajs, times)
    assert calls == [1]
    # The two paths' iterates drift apart by their rounding (tests/float_bounds_extra.py:
    # each step ≤ γ_K κ of the parameters' size, summed over the steps, both paths); the
    # objective is a sum of terms within that of their size, as large as n_obs in all.
    # (The stopping decision is no closer to tol than 1e-6 of it here.)
    assert fast.n_iter_ == general.n_iter_ and fast.converged_ == general.converged_
    drift = fx.em_drift(general, [phase_from_time(times[0])])
    n_obs = sum(y.size for y in trajs)
    objective_tol = drift * (np.abs(general.objective_) + 10 * n_obs)
    assert_within(fast.objective_, general.objective_, objective_tol, "objective")
    np.testing.assert_allclose(
        fast.mean_, general.mean_, rtol=0, atol=drift * np.abs(general.mean_).max()
    )
    np.testing.assert_allclose(
        fast.cov_, general.cov_, rtol=0, atol=drift * np.abs(general.cov_).max()
    )
    assert fast.noise_var_ == pytest.approx(general.noise_var_, rel=drift, abs=0)


def test_whitening_refuses_singular_or_ill_conditioned_gram():
    """Fewer samples than basis functions give a singular Gram matrix: the fit takes the
    grouped path, which needs no inverse of it, and still fits."""
    from dkmp.model.promp.em import _whitening

    basis = NormalizedGaussianBasis(10)
    assert _whitening(basis(np.linspace(0, 1, 100)).T @ basis(np.linspace(0, 1, 100))) is not None
    short = basis(np.linspace(0, 1, 6))
    assert _whitening(short.T @ short) is None
    assert _whitening(np.diag([1.0, 1e-9])) is None
    rng = np.random.default_rng(8)
    trajs = [rng.normal(0, 0.01, (6, 3)) + np.linspace(0, 0.05, 6)[:, None] for _ in range(8)]
    fitted = ProMP().fit(trajs)
    assert fitted.n_groups_ == 1 and np.isfinite(fitted.cov_).all()


def test_values_too_large_or_not_finite_are_named():
    rng = np.random.default_rng(9)
    trajs = [rng.normal(0, 0.01, (20, 3)) for _ in range(4)]
    trajs[2] = trajs[2].copy()
    trajs[2][5, 1] = np.nan
    with pytest.raises(InputError, match=r"trajectories\[2\]"):
        ProMP().fit(trajs)
    with pytest.raises(InputError, match="too large"):
        ProMP().fit([1e200 * np.ones((20, 3))] * 3)


@pytest.mark.parametrize(("n_demos", "n_dims"), [(6, 2), (40, 3)])
def test_squarem_reaches_the_plain_em_optimum_in_fewer_steps(n_demos, n_dims):
    """One sampling: SQUAREM (the default) never lowers the objective, stops at an objective
    no lower than plain EM's, and converges to plain EM's MAP estimate in far fewer steps."""
    rng = np.random.default_rng(40 + n_demos)
    trajs, times = _one_sampling_demos(rng, n_demos, n_dims=n_dims)
    fast = ProMP(n_dims=n_dims).fit(trajs, times)
    plain = ProMP(n_dims=n_dims, acceleration=None).fit(trajs, times)
    assert fast.converged_ and plain.converged_
    assert np.all(np.diff(fast.objective_) >= 0)
    assert fast.objective_[-1] >= plain.objective_[-1]
    assert 0 <= fast.final_change_ < fast.tol
    tight = {"n_dims": n_dims, "tol": 1e-11, "max_iter": 20_000}
    best_fast = ProMP(**tight).fit(trajs, times)
    best_plain = ProMP(**tight, acceleration=None).fit(trajs, times)
    assert best_fast.converged_ and best_plain.converged_
    assert best_fast.n_iter_ < best_plain.n_iter_ / 3
    z = np.linspace(0, 1, 50)
    a, b = best_fast.distribution, best_plain.distribution
    scale = np.abs(b.mean_trajectory(z)).max()
    # Plain EM crawls along the slow directions, so even at this tol it is a little short of
    # the optimum: agreement to 1e-4 of the movement's size (a convergence tolerance, not
    # rounding: their drift is ~1e-9 of it).
    np.testing.assert_allclose(a.mean_trajectory(z), b.mean_trajectory(z), atol=1e-4 * scale)
    np.testing.assert_allclose(
        a.covariance_trajectory(z),
        b.covariance_trajectory(z),
        atol=1e-3 * np.abs(b.covariance_trajectory(z)).max(),
    )
    assert best_fast.noise_var_ == pytest.approx(best_plain.noise_var_, rel=1e-3)


def _toy_evaluate(target: np.ndarray, rate: float, valid=lambda x: True):
    """A linear EM-like map ``F(x) = target + rate (x − target)`` with the objective
    ``−|x − target|²``, which it never decreases; ``valid`` marks the allowed region."""
    calls = []

    def evaluate(theta, strict, objective=True):
        (x,) = theta
        calls.append(x.copy())
        if not valid(x):
            if strict:
                raise AssertionError(f"strict evaluation of an invalid point {x}")
            return None
        return -float(np.sum((x - target) ** 2)), (target + rate * (x - target),)

    return evaluate, calls


def test_squarem_extrapolates_a_slow_fixed_point_iteration():
    from dkmp.model.promp.em import _plain_em, _squarem

    target = np.array([1.0, -2.0])
    evaluate, calls = _toy_evaluate(target, 0.95)
    theta, objective, converged, steps, change = _squarem(evaluate, (np.zeros(2),), 1.0, 200, 1e-12)
    assert converged and steps == len(calls) and 0 <= change < 1e-12
    assert np.all(np.diff(objective) >= 0)
    # Convergence, not rounding: extrapolating a linear map lands on its fixed point.
    np.testing.assert_allclose(theta[0], target, atol=1e-6)
    evaluate, plain_calls = _toy_evaluate(target, 0.95)
    _, _, plain_converged, *_ = _plain_em(evaluate, (np.zeros(2),), 1.0, 2000, 1e-12)
    assert plain_converged and steps < len(plain_calls) / 5


def test_squarem_falls_back_to_em_where_extrapolation_leaves_the_valid_region():
    """An extrapolated point outside the parameters' domain (a covariance that is not
    positive definite, a negative noise) is rejected, not raised: the cycle keeps plain EM.
    Here the first three extrapolations are declared invalid."""
    from dkmp.model.promp.em import _squarem

    target, rate = np.array([1.0, -2.0]), 0.95
    produced = [np.zeros(2)]  # the start and every F(x): the points plain EM visits
    rejected = []

    def evaluate(theta, strict, objective=True):
        (x,) = theta
        extrapolated = not any(np.array_equal(x, p) for p in produced)
        if extrapolated and len(rejected) < 3:
            assert not strict, "an extrapolated point must be evaluated leniently"
            rejected.append(x.copy())
            return None
        nxt = target + rate * (x - target)
        produced.append(nxt)
        return -float(np.sum((x - target) ** 2)), (nxt,)

    theta, objective, converged, steps, _ = _squarem(evaluate, (np.zeros(2),), 1.0, 500, 1e-14)
    assert len(rejected) == 3 and converged and np.all(np.diff(objective) >= 0)
    np.testing.assert_allclose(theta[0], target, atol=1e-6)


@pytest.mark.parametrize("max_iter", [1, 2, 3, 4, 7])
def test_squarem_spends_exactly_max_iter_steps_when_not_converging(max_iter):
    from dkmp.model.promp.em import _squarem

    evaluate, calls = _toy_evaluate(np.array([5.0, 1.0]), 0.999)
    _, objective, converged, steps, _ = _squarem(evaluate, (np.zeros(2),), 1.0, max_iter, 0.0)
    assert not converged and steps == len(calls) == max_iter
    assert np.all(np.diff(objective) >= 0)


def test_acceleration_is_checked_and_saved():
    from dkmp.errors import InputError

    with pytest.raises(InputError, match="acceleration"):
        ProMP(acceleration="aitken")
    assert ProMP(acceleration=None).get_params()["acceleration"] is None
    assert ProMP().get_params()["acceleration"] == "squarem"
