"""Plant blocks against their equations written out by hand."""

import numpy as np
import pytest

import iictrl


def test_mds_plant_is_eq30(rng):
    """m ẍ = u + d − k_p x − k_v ẋ + Δ (1e-12)."""
    m, kp, kv, d = 3.0, 2.0, 0.5, -1.5
    plant = iictrl.mds_plant(m, kp, kv, d)
    for _ in range(20):
        x1, x2, u, Delta = rng.normal(size=4) * 3
        dx = plant.dynamics(0.0, [x1, x2], [u, Delta])
        assert dx[0] == x2
        assert dx[1] == pytest.approx((u + d - kp * x1 - kv * x2 + Delta) / m,
                                      rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(plant.output(0.0, [x1, x2], [u, Delta]),
                                      [x1, x2])


def test_mds_parametrization_is_eq31(rng):
    """ẋ2 = θ_1ᵀφ_1 + θ_2 u + Δ/m with θ, φ of eq. (31)."""
    m, kp, kv, d = 5.0, 1.0, 1.0, 1.0
    plant = iictrl.mds_plant(m, kp, kv, d)
    theta = iictrl.mds_true_parameters(m, kp, kv, d)
    model = iictrl.mds_strict_feedback_model()
    step2 = model.steps[1]
    for _ in range(10):
        x1, x2, u, Delta = rng.normal(size=4)
        phi1 = np.asarray(step2.phi1({"x1": x1, "x2": x2}))
        th1 = np.array([theta[p] for p in step2.theta1])
        rhs = th1 @ phi1 + theta["inv_m"] * u + Delta / m
        assert plant.dynamics(0, [x1, x2], [u, Delta])[1] == pytest.approx(
            rhs, rel=1e-12, abs=1e-12)
    assert model.steps[0].known == {"g1": 1.0}


def test_mds_plant_params_override_at_simulation_time():
    plant = iictrl.mds_plant()
    a = plant.dynamics(0, [1.0, 0.0], [0.0, 0.0])
    b = plant.dynamics(0, [1.0, 0.0], [0.0, 0.0], params={"m": 10.0})
    assert b[1] == pytest.approx(a[1] / 2)


@pytest.mark.parametrize("kwargs, match", [
    (dict(m=0.0), "m must be > 0"), (dict(m=-1.0), "m must be > 0"),
    (dict(k_p=np.nan), "k_p must not contain NaN"),
    (dict(d=np.inf), "d must be finite"),
])
def test_mds_plant_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        iictrl.mds_plant(**kwargs)
