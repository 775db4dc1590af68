"""Tests for components/tracking/metrics.py.

Oracles: scipy.stats.multivariate_normal for the NLL and the entropy (on SPD matrices whose eigenvalues lie
inside the clip range, so clipping is a no-op there), and a plain per-step, per-target loop for the episode
reductions. Property tests check the clipping bounds on huge and tiny eigenvalues.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from components.tracking import metrics
from components.tracking.rewards import reward_labels
from params.world import MetricParams


def _spd_with_eigs(rng: np.random.Generator, lo: float, hi: float, size: int) -> np.ndarray:
    """(size, 2, 2) SPD matrices with log-uniform eigenvalues in [lo, hi] and random rotations."""
    w = np.exp(rng.uniform(math.log(lo), math.log(hi), size=(size, 2)))
    th = rng.uniform(0.0, 2 * math.pi, size=size)
    c, s = np.cos(th), np.sin(th)
    V = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    return (V * w[:, None, :]) @ np.swapaxes(V, -1, -2)


@pytest.mark.parametrize("seed", range(4))
def test_nll_and_entropy_match_scipy(seed):
    rng = np.random.default_rng(seed)
    n = 50
    Sigma = _spd_with_eigs(rng, 1e-2, 1e4, n)
    mu = rng.normal(scale=100.0, size=(n, 2))
    x = mu + rng.normal(scale=30.0, size=(n, 2))
    nll = metrics.gaussian_nll(mu, Sigma, x)
    ent = metrics.gaussian_entropy(Sigma)
    assert nll.shape == (n,) and ent.shape == (n,)
    for i in range(n):
        # Eigenvalues are inside the clip range, so the clipped covariance is Sigma + jitter I.
        ref = multivariate_normal(mean=mu[i], cov=Sigma[i] + 1e-9 * np.eye(2))
        assert nll[i] == pytest.approx(-ref.logpdf(x[i]), rel=1e-9, abs=1e-9)
        assert ent[i] == pytest.approx(ref.entropy(), rel=1e-9, abs=1e-9)


def test_nll_uses_clipped_covariance():
    """A huge covariance is clipped to eig_max, so the NLL equals scipy's on the clipped matrix."""
    Sigma = np.diag([1e12, 1e-12])[None]
    mu = np.zeros((1, 2))
    x = np.array([[5.0, 1e-3]])
    a, b = 250.0**2 + 1e-9, 1e-6 + 1e-9
    clipped = np.diag([a, b])
    # scipy treats a condition number of 6e10 as singular, so the diagonal closed form is the oracle here.
    expected = 0.5 * (math.log(a) + math.log(b) + 25.0 / a + 1e-6 / b + 2 * math.log(2 * math.pi))
    assert metrics.gaussian_nll(mu, Sigma, x)[0] == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(metrics.clip_covariance(Sigma)[0], clipped, rtol=1e-12)
    expected_h = 0.5 * math.log((2 * math.pi * math.e) ** 2 * a * b)
    assert metrics.gaussian_entropy(Sigma)[0] == pytest.approx(expected_h, rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    log_w=st.tuples(st.floats(-30.0, 30.0), st.floats(-30.0, 30.0)),
    theta=st.floats(0.0, 2 * math.pi),
    eig_min=st.floats(1e-8, 1.0),
    span=st.floats(1.0, 1e8),
)
def test_clipped_eigenvalues_inside_range(log_w, theta, eig_min, span):
    w = np.exp(np.array(log_w))
    c, s = math.cos(theta), math.sin(theta)
    V = np.array([[c, -s], [s, c]])
    Sigma = (V * w) @ V.T
    eig_max = eig_min * span
    jitter = 1e-9
    C = metrics.clip_covariance(Sigma, eig_min=eig_min, eig_max=eig_max, jitter=jitter)
    np.testing.assert_array_equal(C, C.T)
    ev = np.linalg.eigvalsh(C)
    tol = 1e-9 * (eig_max + 1.0)
    assert ev.min() >= eig_min + jitter - tol
    assert ev.max() <= eig_max + jitter + tol


def test_clip_is_identity_inside_range():
    rng = np.random.default_rng(3)
    Sigma = _spd_with_eigs(rng, 1.0, 1e4, 20)
    np.testing.assert_allclose(metrics.clip_covariance(Sigma, jitter=0.0), Sigma, rtol=1e-10, atol=1e-10)


def _episode(rng: np.random.Generator, T: int, J: int, never: tuple[int, ...] = ()):
    Sigma = _spd_with_eigs(rng, 1e-2, 1e6, T * J).reshape(T, J, 2, 2)  # some above eig_max = 250^2
    mu = rng.normal(scale=100.0, size=(T, J, 2))
    x = mu + rng.normal(scale=20.0, size=(T, J, 2))
    exist = rng.random((T, J)) < 0.7
    exist[np.arange(T), rng.integers(0, J, size=T)] = True  # at least one target per step
    if J > 1:
        exist[:, 0] = True
    exist[:, list(never)] = False  # slots that never hold a target -> NaN per-target values
    detected = rng.random((T, J)) < 0.2
    x[~exist] = np.nan  # meaningless rows must not matter
    mu[~exist] = np.nan
    return mu, Sigma, x, exist, detected


def _loop_reference(mu, Sigma, x, exist, detected, p: MetricParams):
    """Plain loops over steps and targets, with scipy for the NLL and the entropy."""
    T, J = exist.shape

    def clip(S):
        w, V = np.linalg.eigh(S)
        w = np.clip(w, p.eig_min, p.eig_max)
        return V @ np.diag(w) @ V.T + p.jitter * np.eye(2)

    rmse_t, nll_t, ent_t = np.zeros(T), np.zeros(T), np.zeros(T)
    rd_t, nd_t, ed_t = np.full(T, np.nan), np.full(T, np.nan), np.full(T, np.nan)
    ever = np.zeros(J, dtype=bool)
    sums = {k: np.zeros(J) for k in ("sq", "nll", "ent")}
    counts = np.zeros(J)
    pairs = {k: [] for k in ("sq", "nll", "ent", "sq_d", "nll_d", "ent_d")}
    for t in range(T):
        ever = ever | detected[t]
        sq_all, nll_all, ent_all, sq_d, nll_d, ent_d = [], [], [], [], [], []
        for j in range(J):
            if not exist[t, j]:
                continue
            C = clip(Sigma[t, j])
            sq = float(np.sum((mu[t, j] - x[t, j]) ** 2))
            nll = -multivariate_normal(mean=mu[t, j], cov=C).logpdf(x[t, j])
            ent = multivariate_normal(mean=mu[t, j], cov=C).entropy()
            sq_all.append(sq)
            nll_all.append(nll)
            ent_all.append(ent)
            pairs["sq"].append(sq)
            pairs["nll"].append(nll)
            pairs["ent"].append(ent)
            sums["sq"][j] += sq
            sums["nll"][j] += nll
            sums["ent"][j] += ent
            counts[j] += 1
            if ever[j]:
                sq_d.append(sq)
                nll_d.append(nll)
                ent_d.append(ent)
                pairs["sq_d"].append(sq)
                pairs["nll_d"].append(nll)
                pairs["ent_d"].append(ent)
        rmse_t[t] = math.sqrt(sum(sq_all) / len(sq_all))
        nll_t[t] = sum(nll_all) / len(nll_all)
        ent_t[t] = sum(ent_all) / len(ent_all)
        if sq_d:
            rd_t[t] = math.sqrt(sum(sq_d) / len(sq_d))
            nd_t[t] = sum(nll_d) / len(nll_d)
            ed_t[t] = sum(ent_d) / len(ent_d)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_target = {
            "rmse_per_target": np.sqrt(sums["sq"] / counts),
            "nll_per_target": sums["nll"] / counts,
            "entropy_per_target": sums["ent"] / counts,
        }
    finite = np.isfinite(rd_t)

    def mean(values: list) -> float:
        return sum(values) / len(values) if values else math.nan

    return {
        "rmse": math.sqrt(mean(pairs["sq"])),
        "nll": mean(pairs["nll"]),
        "entropy": mean(pairs["ent"]),
        "rmse_step_mean": rmse_t.mean(),
        "rmse_t": rmse_t,
        "nll_t": nll_t,
        "entropy_t": ent_t,
        "rmse_detected_t": rd_t,
        "nll_detected_t": nd_t,
        "entropy_detected_t": ed_t,
        "rmse_detected": math.sqrt(mean(pairs["sq_d"])),
        "nll_detected": mean(pairs["nll_d"]),
        "entropy_detected": mean(pairs["ent_d"]),
        "rmse_detected_step_mean": rd_t[finite].mean() if finite.any() else math.nan,
        **per_target,
    }


@pytest.mark.parametrize("seed, T, J", [(0, 12, 6), (1, 30, 3), (2, 5, 1), (3, 40, 6)])
def test_episode_metrics_match_loop(seed, T, J):
    rng = np.random.default_rng(seed)
    mu, Sigma, x, exist, detected = _episode(rng, T, J, never=(J - 1,) if J > 1 else ())
    p = MetricParams()
    got = metrics.episode_metrics(mu, Sigma, x, exist, detected, p=p, T_act=3)
    ref = _loop_reference(mu, Sigma, x, exist, detected, p)
    for key, value in ref.items():
        np.testing.assert_allclose(got[key], value, rtol=1e-8, equal_nan=True, err_msg=key)
    np.testing.assert_allclose(got["reward_t"], reward_labels(ref["nll_t"], 3), rtol=1e-9, equal_nan=True)
    if J > 1:
        assert np.isnan(got["nll_per_target"][-1])
        assert np.isfinite(got["nll_per_target"][0])


def test_detected_only_uses_ever_detected_targets():
    """Target 1 is detected at step 1 only; from then on it counts, before that it does not."""
    T, J = 4, 2
    mu = np.zeros((T, J, 2))
    x = np.zeros((T, J, 2))
    x[:, 0] = [3.0, 4.0]  # error 5 px for target 0 (never detected)
    x[:, 1] = [0.0, 1.0]  # error 1 px for target 1
    Sigma = np.tile(np.eye(2), (T, J, 1, 1))
    exist = np.ones((T, J), dtype=bool)
    detected = np.zeros((T, J), dtype=bool)
    detected[1, 1] = True
    out = metrics.episode_metrics(mu, Sigma, x, exist, detected)
    np.testing.assert_allclose(out["rmse_detected_t"], [np.nan, 1.0, 1.0, 1.0], equal_nan=True)
    assert out["rmse_detected"] == pytest.approx(1.0) and out["rmse_detected_step_mean"] == pytest.approx(1.0)
    np.testing.assert_allclose(out["rmse_t"], np.sqrt((25.0 + 1.0) / 2))
    never = metrics.episode_metrics(mu, Sigma, x, exist, np.zeros((T, J), dtype=bool))
    assert math.isnan(never["nll_detected"])
    assert "nll_detected" not in metrics.episode_metrics(mu, Sigma, x, exist)
    assert "reward_t" not in metrics.episode_metrics(mu, Sigma, x, exist)


def test_rmse_is_pooled_over_step_target_pairs_not_a_mean_of_step_rmses():
    """Hand example where the two definitions differ (DESIGN.md section 3, MATT-Diff's `rmse_exist`).

    Step 0: errors 5 px (3-4-5) and 0 px; step 1: 0 px and 0 px; step 2: only target 0 exists, 2 px.
    Pooled: sqrt((25 + 0 + 0 + 0 + 4) / 5) = sqrt(5.8). Per step: sqrt(12.5), 0, 2, mean (sqrt(12.5) + 2) / 3.
    Target 1 is detected at step 0: detected-only pairs are (0, 1) and (1, 1), RMSE 0; target 0 is detected
    at step 1: detected pairs (1, 0) and (2, 0) have errors 0 and 2, so pooled sqrt(4 / 4) = 1 over the four
    detected pairs, while the per-step detected RMSEs are 0 (step 0), 0 (step 1), 2 (step 2), mean 2 / 3.
    NLL is pooled the same way: a mean over the 5 pairs, not over the 3 steps.
    """
    T, J = 3, 2
    mu = np.zeros((T, J, 2))
    x = np.zeros((T, J, 2))
    x[0, 0] = [3.0, 4.0]
    x[2, 0] = [0.0, 2.0]
    x[2, 1] = np.nan
    exist = np.array([[True, True], [True, True], [True, False]])
    Sigma = np.tile(np.eye(2), (T, J, 1, 1))
    detected = np.array([[False, True], [True, False], [False, False]])
    out = metrics.episode_metrics(mu, Sigma, x, exist, detected)
    assert out["rmse"] == pytest.approx(math.sqrt(5.8))
    assert out["rmse_step_mean"] == pytest.approx((math.sqrt(12.5) + 2.0) / 3)
    np.testing.assert_allclose(out["rmse_t"], [math.sqrt(12.5), 0.0, 2.0])
    assert out["rmse_detected"] == pytest.approx(1.0)
    assert out["rmse_detected_step_mean"] == pytest.approx(2.0 / 3)
    nll_pair = 0.5 * (np.array([25.0, 0.0, 0.0, 0.0, 4.0]) + 2 * math.log(2 * math.pi))  # Sigma ~ I
    assert out["nll"] == pytest.approx(nll_pair.mean(), rel=1e-6)
    assert out["nll"] != pytest.approx(out["nll_t"].mean(), rel=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_pooled_rmse_not_below_step_mean_with_constant_targets(seed):
    """Jensen: with the same targets at every step, sqrt(mean of step MSEs) >= mean of sqrt(step MSE)."""
    rng = np.random.default_rng(seed)
    T, J = 25, 4
    mu = rng.normal(scale=50.0, size=(T, J, 2))
    x = mu + rng.normal(scale=rng.uniform(1, 40, size=(T, 1, 1)), size=(T, J, 2))
    exist = np.ones((T, J), dtype=bool)
    exist[:, 3] = False
    Sigma = np.tile(np.eye(2) * 100.0, (T, J, 1, 1))
    out = metrics.episode_metrics(mu, Sigma, x, exist)
    assert out["rmse"] > out["rmse_step_mean"]
    np.testing.assert_allclose(out["nll"], out["nll_t"].mean(), rtol=1e-12)  # constant |J_t|: same mean
    np.testing.assert_allclose(out["entropy"], out["entropy_t"].mean(), rtol=1e-12)


def test_exist_mask_excludes_rows():
    """Changing a non-existing slot, even to NaN or garbage, leaves every value unchanged."""
    rng = np.random.default_rng(9)
    mu, Sigma, x, exist, detected = _episode(rng, 10, 4, never=(2,))
    base = metrics.episode_metrics(mu, Sigma, x, exist, detected)
    mu2, Sigma2, x2 = mu.copy(), Sigma.copy(), x.copy()
    mu2[:, 2] = 1e9
    Sigma2[:, 2] = np.nan
    x2[:, 2] = -1e9
    other = metrics.episode_metrics(mu2, Sigma2, x2, exist, detected)
    for key in ("rmse", "nll", "entropy", "rmse_detected", "nll_detected"):
        assert other[key] == base[key]
    one_step = metrics.step_metrics(mu[0], Sigma[0], x[0], exist[0], detected[0])
    assert one_step["nll"] == pytest.approx(base["nll_t"][0], rel=1e-12)
    assert one_step["rmse"] == pytest.approx(base["rmse_t"][0], rel=1e-12)
    assert metrics.step_nll(mu[0], Sigma[0], x[0], exist[0]) == pytest.approx(base["nll_t"][0], rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    T=st.integers(1, 25),
    J=st.integers(1, 6),
    clip=st.sampled_from([None, MetricParams(eig_min=1e-4, eig_max=30.0**2, jitter=1e-6)]),
)
def test_step_nlls_equal_step_nll_of_every_step_bit_for_bit(seed, T, J, clip):
    """The vectorized series is the per-step function on every step exactly (branches score with it), and
    non-existing slots, even NaN, do not matter."""
    rng = np.random.default_rng(seed)
    mu, Sigma, x, exist, _ = _episode(rng, T, J)
    x = np.where(exist[..., None], x, np.nan)
    series = metrics.step_nlls(mu, Sigma, x, exist, p=clip)
    assert series.shape == (T,)
    one_by_one = [metrics.step_nll(mu[t], Sigma[t], x[t], exist[t], p=clip) for t in range(T)]
    np.testing.assert_array_equal(series, np.array(one_by_one))
    np.testing.assert_array_equal(series, metrics.episode_metrics(mu, Sigma, x, exist, p=clip)["nll_t"])


def test_step_nlls_refuses_a_step_without_targets():
    rng = np.random.default_rng(4)
    mu, Sigma, x, exist, _ = _episode(rng, 5, 3)
    exist[3] = False
    with pytest.raises(ValueError, match=r"step\(s\) \[3\]"):
        metrics.step_nlls(mu, Sigma, x, exist)


def test_step_nlls_names_the_series_shapes_it_expects():
    rng = np.random.default_rng(4)
    mu, Sigma, x, exist, _ = _episode(rng, 5, 3)
    with pytest.raises(ValueError, match=r"mu must have shape \(T, J, 2\) = \(5, 3, 2\) px, got \(5, 2\)"):
        metrics.step_nlls(mu[:, 0], Sigma, x, exist)
    with pytest.raises(ValueError, match=r"exist must be a bool array of shape \(T, J,\)"):
        metrics.step_nlls(mu, Sigma, x, exist[0])


def test_metric_params_are_used():
    Sigma = np.tile(np.diag([1e8, 1.0]), (3, 2, 1, 1))
    mu = np.zeros((3, 2, 2))
    x = np.ones((3, 2, 2))
    exist = np.ones((3, 2), dtype=bool)
    tight = metrics.episode_metrics(mu, Sigma, x, exist, p=MetricParams(eig_max=100.0))
    loose = metrics.episode_metrics(mu, Sigma, x, exist, p=MetricParams(eig_max=1e9))
    assert tight["entropy"] < loose["entropy"]
    expected = metrics.gaussian_entropy(Sigma[0, 0], eig_max=100.0)
    assert tight["entropy"] == pytest.approx(float(expected))


def test_inputs_not_mutated():
    rng = np.random.default_rng(11)
    mu, Sigma, x, exist, detected = _episode(rng, 8, 3)
    Sigma[0, 0] = [[3.0, 1.0], [0.5, 2.0]]  # asymmetric: only the symmetric part is used, the input stays
    arrays = (mu, Sigma, x, exist, detected)
    copies = [a.copy() for a in arrays]
    metrics.episode_metrics(*arrays, T_act=2)
    metrics.step_metrics(mu[0], Sigma[0], x[0], exist[0], detected[0])
    metrics.clip_covariance(Sigma)
    metrics.gaussian_entropy(Sigma)
    metrics.gaussian_nll(np.zeros((3, 2)), Sigma[0], np.ones((3, 2)))
    for before, after in zip(copies, arrays, strict=True):
        np.testing.assert_array_equal(before, after)


def test_step_without_existing_target_raises():
    T, J = 3, 2
    exist = np.ones((T, J), dtype=bool)
    exist[1] = False
    with pytest.raises(ValueError, match=r"step\(s\) \[1\]"):
        metrics.episode_metrics(
            np.zeros((T, J, 2)), np.tile(np.eye(2), (T, J, 1, 1)), np.zeros((T, J, 2)), exist
        )


def _valid(T=3, J=2):
    return {
        "mu": np.zeros((T, J, 2)),
        "Sigma": np.tile(np.eye(2), (T, J, 1, 1)),
        "x_true": np.zeros((T, J, 2)),
        "exist_mask": np.ones((T, J), dtype=bool),
    }


@pytest.mark.parametrize(
    "field, bad, match",
    [
        ("mu", np.zeros((3, 2, 3)), "mu"),
        ("Sigma", np.zeros((3, 2, 2)), "Sigma"),
        ("x_true", np.zeros((3, 3, 2)), "x_true"),
        ("exist_mask", np.ones((3, 2), dtype=int), "exist"),
        ("exist_mask", np.ones(3, dtype=bool), "exist"),
        ("detected_mask", np.ones((2, 2), dtype=bool), "detected_mask"),
        ("Sigma", np.full((3, 2, 2, 2), np.nan), "finite"),
    ],
)
def test_episode_bad_inputs_raise(field, bad, match):
    args = _valid()
    args[field] = bad
    with pytest.raises(ValueError, match=match):
        metrics.episode_metrics(**args)


@pytest.mark.parametrize(
    "call",
    [
        lambda: metrics.gaussian_nll(np.zeros((2, 2)), np.tile(np.eye(2), (3, 1, 1)), np.zeros((2, 2))),
        lambda: metrics.gaussian_nll(np.zeros(2), np.eye(2), np.zeros(3)),
        lambda: metrics.gaussian_entropy(np.eye(3)),
        lambda: metrics.clip_covariance(np.zeros(4)),
        lambda: metrics.clip_covariance(np.eye(2), eig_min=2.0, eig_max=1.0),
        lambda: metrics.clip_covariance(np.eye(2), eig_min=0.0),
        lambda: metrics.step_metrics(
            np.zeros((2, 2)), np.tile(np.eye(2), (2, 1, 1)), np.zeros((2, 2)), np.ones(3, bool)
        ),
    ],
)
def test_component_bad_inputs_raise(call):
    with pytest.raises(ValueError):
        call()


def _rotated(l1: float, l2: float, theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    return R @ np.diag([l1, l2]) @ R.T


def test_step_metrics_by_hand_with_the_detected_variants():
    """step_metrics over existing slots, and the *_detected values over existing & detected slots."""
    mu = np.array([[0.0, 0.0], [3.0, 1.0], [5.0, 5.0], [9.0, 9.0]])
    x = np.array([[1.0, 2.0], [3.0, -1.0], [4.0, 4.0], [0.0, 0.0]])
    Sigma = np.stack([_rotated(4.0, 1.0, 0.3), _rotated(9.0, 2.0, 1.1), _rotated(1.0, 1.0, 0.0), np.eye(2)])
    exist = np.array([True, True, True, False])
    detected = np.array([True, False, True, True])  # slot 3 is detected but does not exist
    p = MetricParams(eig_min=1.5, eig_max=8.0, jitter=0.25)
    out = metrics.step_metrics(mu, Sigma, x, exist, detected, p=p)
    assert set(out) == {"rmse", "nll", "entropy", "rmse_detected", "nll_detected", "entropy_detected"}
    nll = [metrics.gaussian_nll(mu[j], Sigma[j], x[j], 1.5, 8.0, 0.25) for j in range(4)]
    ent = [metrics.gaussian_entropy(Sigma[j], 1.5, 8.0, 0.25) for j in range(4)]
    sq = ((mu - x) ** 2).sum(-1)
    for key, idx in (("", [0, 1, 2]), ("_detected", [0, 2])):
        assert out["rmse" + key] == pytest.approx(math.sqrt(sq[idx].mean()), rel=1e-12)
        assert out["nll" + key] == pytest.approx(float(np.mean([nll[j] for j in idx])), rel=1e-12)
        assert out["entropy" + key] == pytest.approx(float(np.mean([ent[j] for j in idx])), rel=1e-12)
    assert metrics.step_nll(mu, Sigma, x, exist, p=p) == out["nll"]
    assert metrics.step_nll(mu, Sigma, x, exist) != out["nll"]  # the default clipping gives another value
    default = metrics.step_metrics(mu, Sigma, x, exist)
    assert set(default) == {"rmse", "nll", "entropy"} and default["entropy"] != out["entropy"]
    with pytest.raises(
        ValueError, match=r"^detected must be a bool array of shape \(4,\), got int64 \(4,\)$"
    ):
        metrics.step_metrics(mu, Sigma, x, exist, detected.astype(np.int64))


def test_no_detected_target_gives_nan_quietly():
    """Empty detected sets are NaN without numpy warnings (runs with warnings as errors)."""
    rng = np.random.default_rng(12)
    mu, Sigma, x, exist, _ = _episode(rng, 6, 3, never=(2,))  # slot 2 never exists: 0 / 0 per target
    none = np.zeros_like(exist)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        step = metrics.step_metrics(mu[0], Sigma[0], x[0], exist[0], none[0])
        episode = metrics.episode_metrics(mu, Sigma, x, exist, detected_mask=none)
    assert math.isnan(step["nll_detected"]) and math.isnan(step["rmse_detected"])
    assert math.isnan(episode["nll_detected"]) and math.isnan(episode["entropy_detected"])
    assert np.isnan(episode["nll_per_target"][2]) and np.isfinite(episode["nll_per_target"][:2]).all()


def test_low_precision_inputs_are_widened():
    rng = np.random.default_rng(13)
    mu, Sigma, x, exist, detected = _episode(rng, 5, 3)
    mu, Sigma, x = (a.astype(np.float32) for a in (mu, Sigma, x))
    wide = [a.astype(np.float64) for a in (mu, Sigma, x)]
    got = metrics.episode_metrics(mu, Sigma, x, exist, detected)
    want = metrics.episode_metrics(*wide, exist, detected)
    for key in ("rmse", "nll", "entropy"):
        assert got[key] == want[key]
    for one in range(3):
        args = list(wide)
        args[one] = (mu, Sigma, x)[one]
        got = metrics.step_metrics(args[0][0], args[1][0], args[2][0], exist[0])
        assert got == metrics.step_metrics(wide[0][0], wide[1][0], wide[2][0], exist[0])
    S32 = Sigma[0].astype(np.float32)
    np.testing.assert_array_equal(
        metrics.gaussian_entropy(S32), metrics.gaussian_entropy(S32.astype(np.float64))
    )
    np.testing.assert_array_equal(
        metrics.clip_covariance(S32), metrics.clip_covariance(S32.astype(np.float64))
    )
    assert metrics.clip_covariance(S32).dtype == np.float64
    S3 = np.stack([_rotated(3.3, 0.7, t) for t in (0.1, 0.9, 2.0)])
    args32 = tuple(a.astype(np.float32) for a in (rng.normal(size=(3, 2)), S3, rng.normal(size=(3, 2))))
    for one in range(3):
        args = [a.astype(np.float64) for a in args32]
        args[one] = args32[one]
        np.testing.assert_array_equal(
            metrics.gaussian_nll(*args), metrics.gaussian_nll(*(a.astype(np.float64) for a in args32))
        )


def test_clip_covariance_keeps_rotated_matrices_inside_the_range():
    S = np.stack([_rotated(5.0, 2.0, t) for t in (0.3, 1.0, 2.5)])
    np.testing.assert_allclose(metrics.clip_covariance(S, 1.0, 10.0, 0.0), S, rtol=1e-12, atol=1e-12)
    clipped = metrics.clip_covariance(_rotated(50.0, 0.5, 0.7), 1.0, 10.0, 0.0)
    np.testing.assert_allclose(clipped, _rotated(10.0, 1.0, 0.7), rtol=1e-12, atol=1e-12)


def test_only_the_symmetric_part_is_used():
    A = np.array([[3.0, 1.5], [0.1, 2.0]])
    sym = 0.5 * (A + A.T)
    assert metrics.gaussian_entropy(A) == pytest.approx(float(metrics.gaussian_entropy(sym)), rel=1e-14)
    np.testing.assert_allclose(metrics.clip_covariance(A), metrics.clip_covariance(sym), rtol=1e-14)
    mu, x = np.array([0.5, -1.0]), np.array([2.0, 1.0])
    assert metrics.gaussian_nll(mu, A, x) == pytest.approx(float(metrics.gaussian_nll(mu, sym, x)), rel=1e-14)


def test_single_gaussian_nll_is_scipy():
    mu, x, S = np.array([0.5, -1.0]), np.array([2.0, 1.0]), _rotated(4.0, 0.7, 0.9)
    want = -multivariate_normal(mu, S).logpdf(x)
    assert float(metrics.gaussian_nll(mu, S, x, jitter=0.0)) == pytest.approx(want, rel=1e-12)


def test_component_error_messages():
    with pytest.raises(
        ValueError, match=r"^need 0 < eig_min <= eig_max < inf, got eig_min=2.0, eig_max=1.0$"
    ):
        metrics.clip_covariance(np.eye(2), eig_min=2.0, eig_max=1.0)
    for jitter in (math.inf, -1.0):
        with pytest.raises(ValueError, match=rf"^jitter must be finite and >= 0, got {jitter}$"):
            metrics.clip_covariance(np.eye(2), jitter=jitter)
    with pytest.raises(ValueError, match=r"^Sigma must have shape \(\.\.\., 2, 2\) px\^2, got \(4,\)$"):
        metrics.clip_covariance(np.zeros(4))
    with pytest.raises(ValueError, match=r"^Sigma must be finite$"):
        metrics.gaussian_entropy(np.full((2, 2), np.nan))
    bad_shape = r"^mu and x must have shape Sigma.shape\[:-1\] = \(3, 2\) px, got \(3, 2\) and \(2, 2\)$"
    with pytest.raises(ValueError, match=bad_shape):
        metrics.gaussian_nll(np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)), np.zeros((2, 2)))
    for mu, x in ((np.full(2, np.nan), np.zeros(2)), (np.zeros(2), np.full(2, np.nan))):
        with pytest.raises(ValueError, match=r"^mu and x must be finite$"):
            metrics.gaussian_nll(mu, np.eye(2), x)


@pytest.mark.parametrize(
    "field, bad, message",
    [
        ("mu", np.zeros((3, 2, 3)), r"^mu must have shape \(T, J, 2\) = \(3, 2, 2\) px, got \(3, 2, 3\)$"),
        ("Sigma", np.zeros((3, 2, 2)), r"^Sigma must have shape \(T, J, 2, 2\) = \(3, 2, 2, 2\) px\^2, got"),
        ("x_true", np.zeros((3, 3, 2)), r"^x_true must have shape \(T, J, 2\) = \(3, 2, 2\) px, got"),
        ("exist_mask", np.ones(3, dtype=bool), r"^exist must be a bool array of shape \(T, J,\), got bool"),
    ],
)
def test_episode_error_messages_name_the_shapes(field, bad, message):
    args = _valid()
    args[field] = bad
    with pytest.raises(ValueError, match=message):
        metrics.episode_metrics(**args)
    if field != "exist_mask":
        step = {k: v[0] for k, v in _valid().items()}
        step[field] = bad[0]
        with pytest.raises(ValueError, match=message.replace("T, ", "").split(" = ")[0]):
            metrics.step_metrics(step["mu"], step["Sigma"], step["x_true"], step["exist_mask"])


@pytest.mark.parametrize("name", ["mu", "x_true", "Sigma"])
def test_non_finite_values_on_existing_targets_are_named(name):
    args = _valid()
    args[name] = args[name].copy()
    args[name][1, 0] = np.nan
    with pytest.raises(ValueError, match=rf"^{name} must be finite on existing targets$"):
        metrics.episode_metrics(**args)
    args["exist_mask"] = args["exist_mask"].copy()
    args["exist_mask"][1, 0] = False  # the NaN slot does not exist at that step: fine
    metrics.episode_metrics(**args)


def test_a_missing_step_list_is_cut_at_ten():
    T, J = 14, 1
    exist = np.zeros((T, J), dtype=bool)
    exist[0] = True
    with pytest.raises(ValueError, match=r"none at step\(s\) \[1, 2, 3, 4, 5, 6, 7, 8, 9, 10\]$"):
        metrics.episode_metrics(
            np.zeros((T, J, 2)), np.tile(np.eye(2), (T, J, 1, 1)), np.zeros((T, J, 2)), exist
        )
