"""Tests for components/tracking/kalman.py.

The oracle is filterpy's KalmanFilter (one per slot, F = H = I), driven through the same random sequence of
predicts and masked updates as the batched code. Cases cover the paper's noise (R << P, where the naive
P - K P form loses precision), generic SPD noise, and a leading batch axis.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from components.tracking import kalman


def _random_spd(rng: np.random.Generator, scale: float) -> np.ndarray:
    A = rng.normal(size=(2, 2))
    return scale * (A @ A.T + 0.1 * np.eye(2))


def _oracle_run(mu0, P0, Q, R, zs, masks):
    """Run one filterpy filter per slot; returns the final (mu, P)."""
    J = mu0.shape[0]
    filters = []
    for j in range(J):
        kf = KalmanFilter(dim_x=2, dim_z=2)
        kf.x = mu0[j].copy()
        kf.P = P0[j].copy()
        kf.F = np.eye(2)
        kf.H = np.eye(2)
        kf.Q = Q.copy()
        kf.R = R.copy()
        filters.append(kf)
    for z, m in zip(zs, masks, strict=True):
        for j, kf in enumerate(filters):
            kf.predict()
            if m[j]:
                kf.update(z[j])
    return np.stack([kf.x for kf in filters]), np.stack([kf.P for kf in filters])


def _batched_run(mu0, P0, Q, R, zs, masks):
    mu, P = mu0, P0
    for z, m in zip(zs, masks, strict=True):
        mu, P = kalman.predict(mu, P, Q)
        mu, P = kalman.update(mu, P, z, R, m)
    return mu, P


@pytest.mark.parametrize(
    "seed, J, steps, Q_scale, R_scale, p_detect",
    [
        (0, 6, 40, 60.0, 0.0025, 0.5),  # paper-like: Q ~ diag(90, 40), R = 0.05^2 I
        (1, 3, 25, 1.0, 1.0, 0.3),  # generic SPD noise of equal size
        (2, 1, 60, 5.0, 50.0, 0.8),  # R >> Q: the gain is small
        (3, 6, 30, 90.0, 0.0025, 0.0),  # never detected: predict only
        (4, 4, 30, 90.0, 0.0025, 1.0),  # always detected
    ],
)
def test_matches_filterpy(seed, J, steps, Q_scale, R_scale, p_detect):
    rng = np.random.default_rng(seed)
    mu0 = rng.normal(scale=100.0, size=(J, 2))
    P0 = np.stack([np.diag([300.0**2, 200.0**2]) + _random_spd(rng, 100.0) for _ in range(J)])
    Q = _random_spd(rng, Q_scale)
    R = _random_spd(rng, R_scale)
    truth = mu0 + rng.normal(scale=50.0, size=(J, 2))
    zs, masks = [], []
    for _ in range(steps):
        truth = truth + rng.normal(scale=3.0, size=(J, 2))
        zs.append(truth + rng.normal(scale=np.sqrt(R_scale), size=(J, 2)))
        masks.append(rng.random(J) < p_detect)
    mu_o, P_o = _oracle_run(mu0, P0, Q, R, zs, masks)
    mu_b, P_b = _batched_run(mu0, P0, Q, R, zs, masks)
    np.testing.assert_allclose(mu_b, mu_o, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P_b, P_o, rtol=1e-6, atol=1e-9 * R_scale)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), J=st.integers(1, 6), steps=st.integers(1, 15))
def test_matches_filterpy_property(seed, J, steps):
    rng = np.random.default_rng(seed)
    mu0 = rng.normal(scale=100.0, size=(J, 2))
    P0 = np.stack([_random_spd(rng, 1000.0) for _ in range(J)])
    Q = _random_spd(rng, 10.0)
    R = _random_spd(rng, 1.0)
    zs = [rng.normal(scale=100.0, size=(J, 2)) for _ in range(steps)]
    masks = [rng.random(J) < 0.5 for _ in range(steps)]
    mu_o, P_o = _oracle_run(mu0, P0, Q, R, zs, masks)
    mu_b, P_b = _batched_run(mu0, P0, Q, R, zs, masks)
    np.testing.assert_allclose(mu_b, mu_o, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(P_b, P_o, rtol=1e-6, atol=1e-9)


def test_small_R_keeps_precision():
    """With R = 0.05^2 I and P = 300^2, the posterior is ~R; the K R form keeps it to many digits."""
    P = np.diag([300.0**2, 200.0**2])[None]
    R = 0.0025 * np.eye(2)
    mu, P_new = kalman.update(np.zeros((1, 2)), P, np.ones((1, 2)), R, np.array([True]))
    expected = np.diag([1.0 / (1.0 / 300.0**2 + 1.0 / 0.0025), 1.0 / (1.0 / 200.0**2 + 1.0 / 0.0025)])
    np.testing.assert_allclose(P_new[0], expected, rtol=1e-12)
    np.testing.assert_allclose(mu[0], np.diag(expected) / 0.0025, rtol=1e-12)


def test_undetected_rows_unchanged_even_with_nan_measurement():
    rng = np.random.default_rng(5)
    mu = rng.normal(size=(4, 2))
    P = np.stack([_random_spd(rng, 10.0) for _ in range(4)])
    z = rng.normal(size=(4, 2))
    z[[1, 3]] = np.nan
    P[3] = np.nan  # an unused slot may carry NaN beliefs; it must not leak into other rows
    mask = np.array([True, False, True, False])
    mu_new, P_new = kalman.update(mu, P, z, np.eye(2), mask)
    np.testing.assert_array_equal(mu_new[~mask], mu[~mask])
    np.testing.assert_array_equal(P_new[~mask], P[~mask])
    assert not np.allclose(mu_new[mask], mu[mask])
    assert np.isfinite(mu_new).all() and np.isfinite(P_new[:3]).all()


def test_batch_axis_matches_per_bank_calls():
    rng = np.random.default_rng(6)
    B, J = 3, 5
    mu = rng.normal(size=(B, J, 2))
    P = np.stack([[_random_spd(rng, 10.0) for _ in range(J)] for _ in range(B)])
    z = rng.normal(size=(B, J, 2))
    mask = rng.random((B, J)) < 0.5
    Q, R = _random_spd(rng, 1.0), _random_spd(rng, 1.0)
    mu_p, P_p = kalman.predict(mu, P, Q)
    mu_u, P_u = kalman.update(mu_p, P_p, z, R, mask)
    for b in range(B):
        mu_pb, P_pb = kalman.predict(mu[b], P[b], Q)
        mu_ub, P_ub = kalman.update(mu_pb, P_pb, z[b], R, mask[b])
        np.testing.assert_allclose(mu_u[b], mu_ub, rtol=1e-14)
        np.testing.assert_allclose(P_u[b], P_ub, rtol=1e-14)


def test_per_slot_noise_arrays_accepted():
    rng = np.random.default_rng(7)
    J = 3
    mu = rng.normal(size=(J, 2))
    P = np.stack([_random_spd(rng, 10.0) for _ in range(J)])
    Qs = np.stack([_random_spd(rng, 1.0) for _ in range(J)])
    _, P_p = kalman.predict(mu, P, Qs)
    np.testing.assert_allclose(P_p, P + Qs)
    Rs = np.stack([_random_spd(rng, 1.0) for _ in range(J)])
    z = rng.normal(size=(J, 2))
    mask = np.ones(J, dtype=bool)
    _, P_u = kalman.update(mu, P, z, Rs, mask)
    for j in range(J):
        _, P_j = kalman.update(mu[j : j + 1], P[j : j + 1], z[j : j + 1], Rs[j], mask[j : j + 1])
        np.testing.assert_allclose(P_u[j], P_j[0], rtol=1e-13)


@pytest.mark.parametrize("seed", range(5))
def test_outputs_symmetric_psd_and_inputs_unmodified(seed):
    rng = np.random.default_rng(seed)
    J = 6
    mu = rng.normal(scale=100.0, size=(J, 2))
    P = np.stack([_random_spd(rng, 1e4) for _ in range(J)])
    Q, R = np.diag([90.0, 40.0]), 0.0025 * np.eye(2)
    z = rng.normal(scale=100.0, size=(J, 2))
    mask = rng.random(J) < 0.5
    copies = [a.copy() for a in (mu, P, Q, R, z, mask)]
    mu_p, P_p = kalman.predict(mu, P, Q)
    mu_u, P_u = kalman.update(mu_p, P_p, z, R, mask)
    for before, after in zip(copies, (mu, P, Q, R, z, mask), strict=True):
        np.testing.assert_array_equal(before, after)
    assert mu_p is not mu and not np.shares_memory(mu_p, mu)
    np.testing.assert_array_equal(P_u, np.swapaxes(P_u, -1, -2))
    assert (np.linalg.eigvalsh(P_u) > 0).all()
    assert (np.linalg.eigvalsh(P_p) > 0).all()


def _ok():
    return (
        np.zeros((3, 2)),
        np.tile(np.eye(2), (3, 1, 1)),
        np.eye(2),
        np.zeros((3, 2)),
        np.ones(3, dtype=bool),
    )


@pytest.mark.parametrize(
    "field, bad",
    [
        ("mu", np.zeros((3, 3))),
        ("mu", np.zeros(3)),
        ("P", np.zeros((3, 2))),
        ("P", np.zeros((4, 2, 2))),
        ("Q", np.eye(3)),
        ("Q", np.zeros((2, 2, 2))),
    ],
)
def test_predict_bad_shapes_raise(field, bad):
    mu, P, Q, _, _ = _ok()
    args = {"mu": mu, "P": P, "Q": Q}
    args[field] = bad
    with pytest.raises(ValueError, match=field):
        kalman.predict(**args)


@pytest.mark.parametrize(
    "field, bad",
    [
        ("mu", np.zeros((3, 1))),
        ("P", np.zeros((3, 2, 3))),
        ("z", np.zeros((2, 2))),
        ("R", np.eye(1)),
        ("mask", np.ones(4, dtype=bool)),
        ("mask", np.ones(3, dtype=int)),
    ],
)
def test_update_bad_shapes_raise(field, bad):
    mu, P, R, z, mask = _ok()
    args = {"mu": mu, "P": P, "z": z, "R": R, "mask": mask}
    args[field] = bad
    with pytest.raises(ValueError, match=field):
        kalman.update(**args)


def test_singular_innovation_covariance_raises_only_when_detected():
    mu, _, _, z, _ = _ok()
    P = np.zeros((3, 2, 2))
    R = np.zeros((2, 2))
    mask = np.zeros(3, dtype=bool)
    mu_new, P_new = kalman.update(mu, P, z, R, mask)
    np.testing.assert_array_equal(P_new, P)
    mask[1] = True
    with pytest.raises(ValueError, match="positive definite"):
        kalman.update(mu, P, z, R, mask)


def _update_by_hand(mu, P, z, R):
    """One slot, H = I, with numpy's inverse: K = P (P + R)^-1, mu + K (z - mu), K R."""
    K = P @ np.linalg.inv(P + R)
    return mu + K @ (z - mu), K @ R


def test_single_slot_without_a_slot_axis():
    """mu (2,), P (2, 2) is one slot: both functions accept it (the shape check asks only for ndim >= 1)."""
    rng = np.random.default_rng(8)
    mu, P, R, z = rng.normal(size=2), _random_spd(rng, 3.0), _random_spd(rng, 0.5), rng.normal(size=2)
    mu_p, P_p = kalman.predict(mu, P, 0.1 * np.eye(2))
    np.testing.assert_array_equal(P_p, P + 0.1 * np.eye(2))
    mu_u, P_u = kalman.update(mu, P, z, R, np.array(True))
    want_mu, want_P = _update_by_hand(mu, P, z, R)
    np.testing.assert_allclose(mu_u, want_mu, rtol=1e-12)
    np.testing.assert_allclose(P_u, 0.5 * (want_P + want_P.T), rtol=1e-12)


def test_small_covariances_with_det_below_one_are_updated():
    """det(S) < 1 px^4 is still positive definite."""
    mu, z = np.zeros((2, 2)), np.array([[0.3, -0.2], [0.1, 0.1]])
    P = np.tile(0.2 * np.eye(2), (2, 1, 1))
    R = 0.1 * np.eye(2)
    mu_u, P_u = kalman.update(mu, P, z, R, np.ones(2, dtype=bool))
    for j in range(2):
        want_mu, want_P = _update_by_hand(mu[j], P[j], z[j], R)
        np.testing.assert_allclose(mu_u[j], want_mu, rtol=1e-12)
        np.testing.assert_allclose(P_u[j], want_P, rtol=1e-12)


def test_a_singular_undetected_slot_leaves_the_detected_ones_exact():
    rng = np.random.default_rng(9)
    mu, z = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    P = np.stack([_random_spd(rng, 4.0), np.zeros((2, 2)), _random_spd(rng, 2.0)])
    R = np.zeros((2, 2))
    mask = np.array([True, False, True])
    mu_u, P_u = kalman.update(mu, P, z, R, mask)
    np.testing.assert_array_equal(P_u[1], P[1])
    for j in (0, 2):
        want_mu, want_P = _update_by_hand(mu[j], P[j], z[j], R)
        np.testing.assert_allclose(mu_u[j], want_mu, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(P_u[j], want_P, atol=1e-12)


@pytest.mark.parametrize("field", ["mu", "P", "Q"])
def test_predict_computes_and_returns_float64(field):
    """Inputs are widened to float64 (a longdouble argument does not leak into the result)."""
    mu, P, Q, _, _ = _ok()
    args = {"mu": mu + 0.5, "P": 2 * P, "Q": Q}
    ref = kalman.predict(**args)
    args[field] = args[field].astype(np.longdouble)
    out = kalman.predict(**args)
    for got, want in zip(out, ref, strict=True):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("field", ["mu", "P", "z", "R"])
def test_update_computes_and_returns_float64(field):
    rng = np.random.default_rng(10)
    args = {
        "mu": rng.normal(size=(3, 2)),
        "P": np.stack([_random_spd(rng, 2.0) for _ in range(3)]),
        "z": rng.normal(size=(3, 2)),
        "R": _random_spd(rng, 0.3),
        "mask": np.array([True, False, True]),
    }
    ref = kalman.update(**args)
    args[field] = args[field].astype(np.longdouble)
    out = kalman.update(**args)
    for got, want in zip(out, ref, strict=True):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)


def test_error_messages_name_the_argument_and_the_expected_shape():
    mu, P, R, z, mask = _ok()
    with pytest.raises(ValueError, match=r"^mu must have shape \(\.\.\., J, 2\) px, got \(3, 3\)$"):
        kalman.predict(np.zeros((3, 3)), np.zeros((3, 3, 2)), R)
    with pytest.raises(
        ValueError, match=r"^P must have shape mu.shape \+ \(2,\) = \(3, 2, 2\) px\^2, got \(3, 2\)$"
    ):
        kalman.predict(mu, np.zeros((3, 2)), R)
    with pytest.raises(ValueError, match=r"^Q must have shape \(2, 2\) or P.shape = \(3, 2, 2\) px\^2"):
        kalman.predict(mu, P, np.eye(3))
    with pytest.raises(ValueError, match=r"^R must have shape \(2, 2\) or P.shape = \(3, 2, 2\) px\^2"):
        kalman.update(mu, P, z, np.eye(3), mask)
    batched = (np.zeros((2, 3, 2)), np.tile(np.eye(2), (2, 3, 1, 1)), np.zeros((2, 3, 2)), R)
    with pytest.raises(ValueError, match=r"^mask must be a bool array of shape \(2, 3\), got bool \(3,\)$"):
        kalman.update(*batched, mask)
    with pytest.raises(ValueError, match=r"^S = P \+ R must be positive definite on every detected slot$"):
        kalman.update(mu, np.zeros((3, 2, 2)), z, np.zeros((2, 2)), mask)
