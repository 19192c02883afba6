import numpy as np
import pytest

from solvers.identification import Parameter, fit


def test_recovers_exponential_parameters_with_noise():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 2, 200)
    y = 2.5 * np.exp(-1.3 * t) + 0.01 * rng.normal(size=t.size)
    res = fit(lambda p: p["a"] * np.exp(-p["k"] * t) - y,
              [Parameter("a", 1.0, 0.0, 10.0), Parameter("k", 0.5, 0.0, 5.0)], starts=3)
    assert res.params["a"] == pytest.approx(2.5, rel=0.02)
    assert res.params["k"] == pytest.approx(1.3, rel=0.02)
    assert res.identifiable == {"a": True, "k": True}
    assert res.rmse == pytest.approx(0.01, rel=0.2)


def test_unidentifiable_parameter_is_flagged():
    t = np.linspace(0, 1, 50)
    y = 3.0 * t
    # only the product a*b is determined by the data
    res = fit(lambda p: p["a"] * p["b"] * t - y,
              [Parameter("a", 1.0, 0.1, 10.0), Parameter("b", 1.0, 0.1, 10.0)])
    assert res.params["a"] * res.params["b"] == pytest.approx(3.0, rel=1e-6)
    assert not (res.identifiable["a"] and res.identifiable["b"])


def test_vector_parameter_and_bounds():
    x = np.arange(5.0)
    res = fit(lambda p: p["w"] - x, [Parameter("w", 0.5, 0.0, 3.0, size=5)])
    np.testing.assert_allclose(res.params["w"], np.clip(x, 0, 3), atol=1e-5)
