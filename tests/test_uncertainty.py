"""The calibrated endpoint region: coverage on a problem with a known answer, and in use."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dkmp.errors import InputError, ModelFileError
from dkmp.model.uncertainty import ConformalRegion, chi3_quantile


def test_chi3_quantile():
    # Known values of the chi-square distribution with 3 degrees of freedom, as tabulated (to
    # four decimals; the bisection itself is good to ~1e-14).
    assert chi3_quantile(0.9) == pytest.approx(6.2514, abs=1e-4)
    assert chi3_quantile(0.5) == pytest.approx(2.3660, abs=1e-4)


@pytest.mark.parametrize("coverage", [0.8, 0.9])
def test_conformal_coverage_on_a_known_problem(coverage):
    """Endpoint errors are 3-D Gaussian with a spread that grows with the scene's difficulty
    score; the calibrated region must hold the stated fraction of fresh cases from the same
    distribution (the conformal guarantee), and be wider for harder scenes."""
    rng = np.random.default_rng(0)

    def cases(n):
        scores = rng.uniform(0.5, 4.0, n)
        errors = np.linalg.norm(rng.normal(0, 0.002 * scores[:, None], (n, 3)), axis=1)
        return errors, scores

    region = ConformalRegion.fit(*cases(499), coverage=coverage)
    assert region.n_calibration == 499 and region.guaranteed_coverage >= coverage
    errors, scores = cases(20000)
    hit = (errors <= region.radius(scores)).mean()
    assert coverage - 0.02 <= hit <= coverage + 0.03, hit
    assert region.radius(4.0) > 2 * region.radius(0.5)
    # The Gaussian with the same radius has that coverage too: radius / root · root, two
    # roundings (the same root: the same bisection), far within the default rel=1e-6.
    std = region.gaussian_std(2.0)
    assert region.radius(2.0) == pytest.approx(std * math.sqrt(chi3_quantile(coverage)))


def test_few_calibration_cases_fall_back_to_the_largest():
    region = ConformalRegion.fit(np.array([0.001, 0.002, 0.003]), np.ones(3), 0.9)
    assert region.guaranteed_coverage == 3 / 4  # rank / (n + 1), exact in binary
    # 0.003 / (1 + 1) · (1 + 1): a division and a product by 2, exact up to one rounding of
    # 0.003's decimal (the default rel=1e-6 is far above).
    assert region.radius(1.0) == pytest.approx(0.003)


def test_policy_band_is_calibrated(trained_policy, toy_phantom):
    test = toy_phantom.subset("test")
    pts = np.stack([d.landmarks for d in test])
    pred = trained_policy.predict(pts)
    errors = np.linalg.norm(pred.endpoint - np.stack([d.positions[-1] for d in test]), axis=1)
    # Few test scenes here: the coverage is reported by `dkmp study`; here the mechanics.
    assert pred.endpoint_radius.shape == (len(test),) and (pred.endpoint_radius > 0).all()
    assert (errors <= pred.endpoint_radius).mean() >= 0.5
    # The band at the end of the trajectory is that spread, not a fixed 1 mm (within 10 %:
    # the conditioned covariance adds to it, not rounding).
    np.testing.assert_allclose(pred.std[:, -1].min(axis=1), pred.endpoint_std, rtol=0.1)
    d = trained_policy.predict(pts[0]).to_dict()
    assert d["endpoint_region_radius"] > 0.001
    assert d["endpoint_region_coverage"] == trained_policy.calibration.coverage


def test_gaussian_std_is_the_radius_over_the_chi3_root():
    """χ²₃⁻¹(coverage) is derived once per region (not per prediction): the same numbers."""
    region = ConformalRegion.fit(np.array([0.001, 0.004, 0.002, 0.003]), np.arange(1.0, 5.0))
    scores = np.array([0.3, 1.0, 4.0])
    root = math.sqrt(chi3_quantile(region.coverage))
    np.testing.assert_array_equal(region.gaussian_std(scores), region.radius(scores) / root)
    assert region.gaussian_std(2.0) == region.radius(2.0) / root
    other = dataclasses.replace(region, coverage=0.8)
    assert other.gaussian_std(2.0) == other.radius(2.0) / math.sqrt(chi3_quantile(0.8))
    with pytest.raises(InputError, match="coverage"):
        ConformalRegion(1.0, 0.1, 1.0, 10, 0.9)


def test_calibration_read_from_a_model_file_is_checked():
    region = ConformalRegion.fit(np.array([0.001, 0.004, 0.002, 0.003]), np.arange(1.0, 5.0))
    good = region.to_dict()
    assert ConformalRegion.from_dict(good, "m") == region
    for bad in (1.5, 1.0, 0.0, float("nan")):
        with pytest.raises(ModelFileError, match="m: the endpoint calibration holds invalid"):
            ConformalRegion.from_dict({**good, "coverage": bad}, "m")
    with pytest.raises(ModelFileError, match="invalid values"):
        ConformalRegion.from_dict({**good, "quantile": -1.0}, "m")
    with pytest.raises(ModelFileError, match="incomplete"):
        ConformalRegion.from_dict({k: v for k, v in good.items() if k != "offset"}, "m")
