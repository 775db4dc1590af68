"""Tracking metrics: per-target Gaussian NLL and aggregate NLL, eq. (2) `eq:nll_aggregate`; RMSE; entropy.

Per target j at step t (paper section III-A `subsec:problem`, n_y = 2):

    NLL_t^(j) = 1/2 [ ln|Sigma| + (y - mu)^T Sigma^{-1} (y - mu) + 2 ln(2 pi) ]
    NLL_t     = (1/|J_t|) sum_{j in J_t} NLL_t^(j)                                  eq. (2) `eq:nll_aggregate`
    H_t^(j)   = 1/2 ln|2 pi e Sigma|                        (differential entropy of the belief)

where J_t is the set of existing targets. As in MATT-Diff, NLL and entropy use a clipped covariance: the
eigenvalues of Sigma are clipped to [eig_min, eig_max] and jitter * I is added (MetricParams), so that an
unobserved belief that grows without bound, or a collapsed one, gives a finite value.

Episode reductions (DESIGN.md section 3, paper section V-A "Evaluation metrics"), pooled over the
(step, existing target) pairs as MATT-Diff's evaluation code does (`rmse_exist`, `nll`, `entropy`) [MD]:

* ``rmse = sqrt( sum_{t, j in J_t} ||mu_t^(j) - y_t^(j)||^2 / sum_t |J_t| )`` px, over all existing
  targets, detected or not; ``nll`` and ``entropy`` are the means of NLL_t^(j) and H_t^(j) over the same
  pairs. With a constant number of targets (the environment's: targets neither appear nor vanish) the
  pooled NLL and entropy equal the means over steps of eq. (2) and of the per-step entropy, but the pooled
  RMSE is not the mean of the per-step RMSEs (then never smaller than it, by Jensen's inequality); that
  mean is kept as the extra value ``rmse_step_mean``.
* Per step: ``rmse_t[t] = sqrt( mean_{j in J_t} ||mu_t^(j) - y_t^(j)||^2 )``, ``nll_t[t]`` is eq. (2) and
  ``entropy_t[t]`` the mean entropy over J_t.
* Detected-only variants restrict J_t to the existing targets that have been detected at least once at or
  before step t (``cumulative OR`` of the detection mask over time): the per-step values are computed over
  that set as above (NaN where it is empty), the episode values are pooled over its (step, target) pairs
  (``rmse_detected_step_mean`` is the mean of the per-step RMSEs over the steps where the set is non-empty),
  and all are NaN when no target is ever detected.
* Per-target episode values pool target j's pairs: the means of its per-step values over the steps where
  it exists (for RMSE the square root of the mean squared error); NaN for a slot that never holds a target.
"""

from __future__ import annotations

import math

import numpy as np

from components.tracking.rewards import reward_labels
from params.world import MetricParams

__all__ = [
    "clip_covariance",
    "episode_metrics",
    "gaussian_entropy",
    "gaussian_nll",
    "step_metrics",
    "step_nll",
    "step_nlls",
]

_LOG_2PI = math.log(2.0 * math.pi)


def _check_clip(eig_min: float, eig_max: float, jitter: float) -> None:
    if not (0.0 < eig_min <= eig_max) or not math.isfinite(eig_max):
        raise ValueError(f"need 0 < eig_min <= eig_max < inf, got eig_min={eig_min}, eig_max={eig_max}")
    if not (0.0 <= jitter < math.inf):
        raise ValueError(f"jitter must be finite and >= 0, got {jitter}")


def _check_cov(Sigma: np.ndarray) -> None:
    if Sigma.ndim < 2 or Sigma.shape[-2:] != (2, 2):
        raise ValueError(f"Sigma must have shape (..., 2, 2) px^2, got {Sigma.shape}")
    if not np.isfinite(Sigma).all():
        raise ValueError("Sigma must be finite")


def _clipped_eigh(
    Sigma: np.ndarray, eig_min: float, eig_max: float, jitter: float
) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (..., 2) and eigenvectors (..., 2, 2) of the clipped symmetric part of Sigma."""
    sym = 0.5 * (Sigma + np.swapaxes(Sigma, -1, -2))
    w, V = np.linalg.eigh(sym)
    return np.clip(w, eig_min, eig_max) + jitter, V


def clip_covariance(
    Sigma: np.ndarray, eig_min: float = 1e-6, eig_max: float = 250.0**2, jitter: float = 1e-9
) -> np.ndarray:
    """Clip the eigenvalues of Sigma to [eig_min, eig_max] and add jitter * I (the covariance of eq. (2)).

    Only the symmetric part 0.5 (Sigma + Sigma^T) is used.

    Args:
        Sigma: (..., 2, 2) px^2 covariances.
        eig_min: smallest eigenvalue kept, px^2 (> 0).
        eig_max: largest eigenvalue kept, px^2 (>= eig_min).
        jitter: added to the diagonal after clipping, px^2 (>= 0).

    Returns:
        (..., 2, 2) px^2 symmetric positive definite matrices with eigenvalues in
        [eig_min + jitter, eig_max + jitter].

    Raises:
        ValueError: on a wrong shape, a non-finite Sigma or inconsistent bounds.
    """
    Sigma = np.asarray(Sigma, dtype=np.float64)
    _check_cov(Sigma)
    _check_clip(eig_min, eig_max, jitter)
    w, V = _clipped_eigh(Sigma, eig_min, eig_max, jitter)
    C = (V * w[..., None, :]) @ np.swapaxes(V, -1, -2)
    return 0.5 * (C + np.swapaxes(C, -1, -2))


def gaussian_nll(
    mu: np.ndarray,
    Sigma: np.ndarray,
    x: np.ndarray,
    eig_min: float = 1e-6,
    eig_max: float = 250.0**2,
    jitter: float = 1e-9,
) -> np.ndarray:
    """Per-target NLL_t^(j) of eq. (2) `eq:nll_aggregate`: -ln N(x; mu, clip(Sigma)) for a 2-D Gaussian.

    Args:
        mu: (..., 2) px belief means.
        Sigma: (..., 2, 2) px^2 belief covariances (clipped with ``clip_covariance`` before use).
        x: (..., 2) px true positions.
        eig_min, eig_max, jitter: clipping bounds, px^2 (see ``clip_covariance``).

    Returns:
        (...) NLL in nats.

    Raises:
        ValueError: on mismatched shapes or non-finite inputs.
    """
    mu = np.asarray(mu, dtype=np.float64)
    Sigma = np.asarray(Sigma, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    _check_cov(Sigma)
    if mu.shape != Sigma.shape[:-1] or x.shape != mu.shape:
        raise ValueError(
            f"mu and x must have shape Sigma.shape[:-1] = {Sigma.shape[:-1]} px, got {mu.shape} and {x.shape}"
        )
    if not (np.isfinite(mu).all() and np.isfinite(x).all()):
        raise ValueError("mu and x must be finite")
    _check_clip(eig_min, eig_max, jitter)
    w, V = _clipped_eigh(Sigma, eig_min, eig_max, jitter)
    # Mahalanobis term in the eigenbasis: (x - mu)^T V diag(1/w) V^T (x - mu).
    e = (np.swapaxes(V, -1, -2) @ (x - mu)[..., None])[..., 0]
    maha = np.sum(e * e / w, axis=-1)
    return 0.5 * (np.sum(np.log(w), axis=-1) + maha + 2.0 * _LOG_2PI)


def gaussian_entropy(
    Sigma: np.ndarray, eig_min: float = 1e-6, eig_max: float = 250.0**2, jitter: float = 1e-9
) -> np.ndarray:
    """Differential entropy 1/2 ln|2 pi e clip(Sigma)| of a 2-D Gaussian belief.

    Args:
        Sigma: (..., 2, 2) px^2 belief covariances (clipped with ``clip_covariance`` before use).
        eig_min, eig_max, jitter: clipping bounds, px^2 (see ``clip_covariance``).

    Returns:
        (...) entropy in nats (of a density over px^2).

    Raises:
        ValueError: on a wrong shape, a non-finite Sigma or inconsistent bounds.
    """
    Sigma = np.asarray(Sigma, dtype=np.float64)
    _check_cov(Sigma)
    _check_clip(eig_min, eig_max, jitter)
    w, _ = _clipped_eigh(Sigma, eig_min, eig_max, jitter)
    return 0.5 * (2.0 * (_LOG_2PI + 1.0) + np.sum(np.log(w), axis=-1))


def _prepare(
    mu: np.ndarray, Sigma: np.ndarray, x_true: np.ndarray, exist: np.ndarray, lead: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate (J,) (lead "") or (T, J) (lead "T, ") inputs; unused rows become 0 mean, I covariance."""
    mu = np.asarray(mu, dtype=np.float64)
    Sigma = np.asarray(Sigma, dtype=np.float64)
    x_true = np.asarray(x_true, dtype=np.float64)
    exist = np.asarray(exist)
    n = 2 if lead else 1
    if exist.dtype != np.bool_ or exist.ndim != n:
        raise ValueError(f"exist must be a bool array of shape ({lead}J,), got {exist.dtype} {exist.shape}")
    if mu.shape != exist.shape + (2,):
        raise ValueError(f"mu must have shape ({lead}J, 2) = {exist.shape + (2,)} px, got {mu.shape}")
    if x_true.shape != mu.shape:
        raise ValueError(f"x_true must have shape ({lead}J, 2) = {mu.shape} px, got {x_true.shape}")
    if Sigma.shape != mu.shape + (2,):
        raise ValueError(f"Sigma must have shape ({lead}J, 2, 2) = {mu.shape + (2,)} px^2, got {Sigma.shape}")
    n_exist = exist.sum(axis=-1)
    if (n_exist == 0).any():
        bad = np.flatnonzero(np.atleast_1d(n_exist == 0))
        raise ValueError(
            f"every step needs at least one existing target; none at step(s) {bad[:10].tolist()}"
        )
    e2 = exist[..., None]
    e3 = exist[..., None, None]
    for name, a, m in (("mu", mu, e2), ("x_true", x_true, e2), ("Sigma", Sigma, e3)):
        if not np.isfinite(np.where(m, a, 0.0)).all():
            raise ValueError(f"{name} must be finite on existing targets")
    mu = np.where(e2, mu, 0.0)
    x_true = np.where(e2, x_true, 0.0)
    Sigma = np.where(e3, Sigma, np.eye(2))
    return mu, Sigma, x_true, exist


def _per_target(mu, Sigma, x_true, p: MetricParams):
    """Squared error (px^2), NLL and entropy (nats) of every slot; same leading shape as mu[..., 0]."""
    sq = np.sum((mu - x_true) ** 2, axis=-1)
    nll = gaussian_nll(mu, Sigma, x_true, p.eig_min, p.eig_max, p.jitter)
    ent = gaussian_entropy(Sigma, p.eig_min, p.eig_max, p.jitter)
    return sq, nll, ent


def _masked_step_means(sq, nll, ent, mask):
    """Per-step RMSE, mean NLL and mean entropy over the slots in ``mask`` (NaN where the mask is empty)."""
    count = mask.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.sqrt(np.where(mask, sq, 0.0).sum(axis=-1) / count)
        nll_m = np.where(mask, nll, 0.0).sum(axis=-1) / count
        ent_m = np.where(mask, ent, 0.0).sum(axis=-1) / count
    return rmse, nll_m, ent_m


def _pooled(values: np.ndarray, mask: np.ndarray) -> float:
    """Mean of ``values`` over the True entries of ``mask`` (same shape); NaN when there are none."""
    n = int(mask.sum())
    return float(np.where(mask, values, 0.0).sum() / n) if n else math.nan


def step_nll(
    mu: np.ndarray, Sigma: np.ndarray, x_true: np.ndarray, exist: np.ndarray, p: MetricParams | None = None
) -> float:
    """Eq. (2) `eq:nll_aggregate`: NLL_t = mean over existing targets of NLL_t^(j), for one step.

    Args:
        mu: (J, 2) px belief means.
        Sigma: (J, 2, 2) px^2 belief covariances.
        x_true: (J, 2) px true positions (rows of non-existing slots are ignored and may be NaN).
        exist: (J,) bool, True where the slot holds a target.
        p: covariance clipping; ``MetricParams()`` defaults when None.

    Returns:
        NLL_t in nats.

    Raises:
        ValueError: on wrong shapes, no existing target, or non-finite values on an existing target.
    """
    return step_metrics(mu, Sigma, x_true, exist, p=p)["nll"]


def step_nlls(
    mu: np.ndarray, Sigma: np.ndarray, x_true: np.ndarray, exist: np.ndarray, p: MetricParams | None = None
) -> np.ndarray:
    """Eq. (2) `eq:nll_aggregate` of T steps at once: `step_nll` of each step, in one vectorized pass.

    The same operations as `step_nll` on every step (eigen-decomposition per matrix, sums over a step's
    targets), so each value equals `step_nll` of that step bit for bit; a branch or a decision's reached
    states score their H steps with one call instead of H.

    Args:
        mu: (T, J, 2) px belief means.
        Sigma: (T, J, 2, 2) px^2 belief covariances.
        x_true: (T, J, 2) px true positions (rows of non-existing slots are ignored and may be NaN).
        exist: (T, J) bool, True where the slot holds a target.
        p: covariance clipping; ``MetricParams()`` defaults when None.

    Returns:
        (T,) NLL_t in nats.

    Raises:
        ValueError: on wrong shapes, a step without existing targets, or non-finite values on an existing
            target.
    """
    p = MetricParams() if p is None else p
    mu, Sigma, x_true, exist = _prepare(mu, Sigma, x_true, exist, lead="T, ")
    sq, nll, ent = _per_target(mu, Sigma, x_true, p)
    return _masked_step_means(sq, nll, ent, exist)[1]


def step_metrics(
    mu: np.ndarray,
    Sigma: np.ndarray,
    x_true: np.ndarray,
    exist: np.ndarray,
    detected: np.ndarray | None = None,
    p: MetricParams | None = None,
) -> dict[str, float]:
    """RMSE, eq. (2) `eq:nll_aggregate` NLL and mean entropy over the existing targets of one step.

    Args:
        mu: (J, 2) px belief means.
        Sigma: (J, 2, 2) px^2 belief covariances.
        x_true: (J, 2) px true positions (rows of non-existing slots are ignored and may be NaN).
        exist: (J,) bool, True where the slot holds a target.
        detected: optional (J,) bool; when given, the ``*_detected`` values are computed over the existing
            targets where it is True (pass "ever detected so far" for the episode definition). NaN if none.
        p: covariance clipping; ``MetricParams()`` defaults when None.

    Returns:
        ``{"rmse": px, "nll": nats, "entropy": nats}``, plus ``rmse_detected``, ``nll_detected`` and
        ``entropy_detected`` when ``detected`` is given.

    Raises:
        ValueError: on wrong shapes, no existing target, or non-finite values on an existing target.
    """
    p = MetricParams() if p is None else p
    mu, Sigma, x_true, exist = _prepare(mu, Sigma, x_true, exist, lead="")
    sq, nll, ent = _per_target(mu, Sigma, x_true, p)
    rmse, nll_m, ent_m = _masked_step_means(sq, nll, ent, exist)
    out = {"rmse": float(rmse), "nll": float(nll_m), "entropy": float(ent_m)}
    if detected is not None:
        detected = np.asarray(detected)
        if detected.dtype != np.bool_ or detected.shape != exist.shape:
            raise ValueError(
                f"detected must be a bool array of shape {exist.shape}, got {detected.dtype} {detected.shape}"
            )
        r_d, n_d, e_d = _masked_step_means(sq, nll, ent, exist & detected)
        out.update(rmse_detected=float(r_d), nll_detected=float(n_d), entropy_detected=float(e_d))
    return out


def episode_metrics(
    mu: np.ndarray,
    Sigma: np.ndarray,
    x_true: np.ndarray,
    exist_mask: np.ndarray,
    detected_mask: np.ndarray | None = None,
    p: MetricParams | None = None,
    T_act: int | None = None,
) -> dict[str, float | np.ndarray]:
    """Episode RMSE, NLL (eq. (2) `eq:nll_aggregate` pooled over steps) and entropy, with their variants.

    The exact reductions are given in the module docstring.

    Args:
        mu: (T, J, 2) px belief means per step.
        Sigma: (T, J, 2, 2) px^2 belief covariances per step.
        x_true: (T, J, 2) px true positions (rows of non-existing slots are ignored and may be NaN).
        exist_mask: (T, J) bool, True where the slot holds a target at that step.
        detected_mask: optional (T, J) bool, True where the target was detected at that step; enables the
            detected-only values.
        p: covariance clipping; ``MetricParams()`` defaults when None.
        T_act: executed steps per plan; when given, ``reward_t`` holds the eq. (8) `eq:reward_target` labels.

    Returns:
        A dict with

        * ``rmse`` px, ``nll`` nats, ``entropy`` nats: pooled over the (step, existing target) pairs
          (floats), and ``rmse_step_mean`` px, the mean of ``rmse_t``;
        * ``rmse_t``, ``nll_t``, ``entropy_t``: (T,) per-step values;
        * ``rmse_per_target``, ``nll_per_target``, ``entropy_per_target``: (J,), NaN for never-existing slots;
        * with ``detected_mask``: ``rmse_detected``, ``nll_detected``, ``entropy_detected`` (pooled) and
          ``rmse_detected_step_mean`` (floats, NaN if nothing is ever detected) and the (T,) arrays
          ``rmse_detected_t``, ``nll_detected_t``, ``entropy_detected_t`` (NaN before the first detection);
        * with ``T_act``: ``reward_t`` (T,) from ``rewards.reward_labels(nll_t, T_act)``.

    Raises:
        ValueError: on wrong shapes, a step without existing targets, or non-finite values on existing
            targets.
    """
    p = MetricParams() if p is None else p
    mu, Sigma, x_true, exist = _prepare(mu, Sigma, x_true, exist_mask, lead="T, ")
    sq, nll, ent = _per_target(mu, Sigma, x_true, p)  # (T, J) each
    rmse_t, nll_t, ent_t = _masked_step_means(sq, nll, ent, exist)
    out: dict[str, float | np.ndarray] = {
        "rmse": math.sqrt(_pooled(sq, exist)),
        "nll": _pooled(nll, exist),
        "entropy": _pooled(ent, exist),
        "rmse_step_mean": float(rmse_t.mean()),
        "rmse_t": rmse_t,
        "nll_t": nll_t,
        "entropy_t": ent_t,
    }
    steps_alive = exist.sum(axis=0)  # (J,)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["rmse_per_target"] = np.sqrt(np.where(exist, sq, 0.0).sum(axis=0) / steps_alive)
        out["nll_per_target"] = np.where(exist, nll, 0.0).sum(axis=0) / steps_alive
        out["entropy_per_target"] = np.where(exist, ent, 0.0).sum(axis=0) / steps_alive

    if detected_mask is not None:
        detected_mask = np.asarray(detected_mask)
        if detected_mask.dtype != np.bool_ or detected_mask.shape != exist.shape:
            raise ValueError(
                f"detected_mask must be a bool array of shape (T, J) = {exist.shape}, "
                f"got {detected_mask.dtype} {detected_mask.shape}"
            )
        ever = np.logical_or.accumulate(detected_mask, axis=0) & exist
        r_d, n_d, e_d = _masked_step_means(sq, nll, ent, ever)
        any_steps = ever.any(axis=1)
        out["rmse_detected"] = math.sqrt(_pooled(sq, ever))
        out["nll_detected"] = _pooled(nll, ever)
        out["entropy_detected"] = _pooled(ent, ever)
        out["rmse_detected_step_mean"] = float(r_d[any_steps].mean()) if any_steps.any() else math.nan
        for name, per_step in (("rmse", r_d), ("nll", n_d), ("entropy", e_d)):
            out[f"{name}_detected_t"] = per_step

    if T_act is not None:
        out["reward_t"] = reward_labels(nll_t, T_act)
    return out
