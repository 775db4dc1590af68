"""Batched Kalman beliefs over target slots, F = I, H = I (paper `subsec:problem`, DESIGN.md section 3).

The paper keeps one Kalman filter per target; the per-target NLL of eq. (2) `eq:nll_aggregate` and the
reward of eq. (8) `eq:reward_target` are computed from these beliefs. The motion model is a random walk
(F = I, process noise Q per step) and the sensor measures the position directly (H = I, noise R), so

    predict:  mu^- = mu,                 P^- = P + Q
    update:   S = P^- + R,  K = P^- S^{-1},  mu^+ = mu^- + K (z - mu^-),
              P^+ = (I - K) P^- (I - K)^T + K R K^T       (Joseph form)
                  = K R = P^- S^{-1} R                       (because I - K = R S^{-1} when H = I)

The last form is what is computed: it is algebraically the Joseph form, it keeps full relative precision
when R << P (R = 0.05^2 px^2 against P ~ 300^2 px^2 in the paper's setting) where P - K P cancels, and it
costs one 2 x 2 product. The result is symmetrized to remove rounding asymmetry.

Both functions are pure (new arrays, inputs untouched) and vectorized over every leading axis, so a bank of
J filters, or B banks of J filters, is one call. The 2 x 2 inverse is written in closed form: the simulator
calls these every step, and a batched ``np.linalg.inv`` costs more than the whole update.
"""

from __future__ import annotations

import numpy as np

__all__ = ["predict", "update"]

_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])


def _check_mean_cov(mu: np.ndarray, P: np.ndarray) -> None:
    if mu.ndim < 1 or mu.shape[-1] != 2:
        raise ValueError(f"mu must have shape (..., J, 2) px, got {mu.shape}")
    if P.shape != mu.shape + (2,):
        raise ValueError(f"P must have shape mu.shape + (2,) = {mu.shape + (2,)} px^2, got {P.shape}")


def _check_noise(name: str, N: np.ndarray, P: np.ndarray) -> None:
    if N.shape != (2, 2) and N.shape != P.shape:
        raise ValueError(f"{name} must have shape (2, 2) or P.shape = {P.shape} px^2, got {N.shape}")


def predict(mu: np.ndarray, P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman predict with F = I: mu^- = mu, P^- = P + Q.

    Args:
        mu: (..., J, 2) px, belief means (any number of leading batch axes).
        P: (..., J, 2, 2) px^2, belief covariances.
        Q: (2, 2) px^2 process noise per step, shared by every slot, or an array of P's shape.

    Returns:
        (mu, P): a copy of ``mu`` (..., J, 2) px and the predicted covariances (..., J, 2, 2) px^2.

    Raises:
        ValueError: if the shapes do not match the ones above.
    """
    mu = np.asarray(mu, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    _check_mean_cov(mu, P)
    _check_noise("Q", Q, P)
    return mu.copy(), P + Q


def update(
    mu: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update with H = I (Joseph form, evaluated as K R) on the slots where ``mask`` is True.

    Rows where ``mask`` is False are returned unchanged, whatever ``z`` holds there (NaN is fine).

    Args:
        mu: (..., J, 2) px, predicted means.
        P: (..., J, 2, 2) px^2, predicted covariances.
        z: (..., J, 2) px, measured positions (read only where ``mask`` is True).
        R: (2, 2) px^2 measurement noise, shared by every slot, or an array of P's shape.
        mask: (..., J) bool, True where the target was detected at this step.

    Returns:
        (mu, P): updated means (..., J, 2) px and covariances (..., J, 2, 2) px^2, exactly symmetric.

    Raises:
        ValueError: if the shapes do not match the ones above, or if S = P + R is singular on a detected slot.
    """
    mu = np.asarray(mu, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    mask = np.asarray(mask)
    _check_mean_cov(mu, P)
    _check_noise("R", R, P)
    if z.shape != mu.shape:
        raise ValueError(f"z must have shape mu.shape = {mu.shape} px, got {z.shape}")
    if mask.shape != mu.shape[:-1] or mask.dtype != np.bool_:
        raise ValueError(f"mask must be a bool array of shape {mu.shape[:-1]}, got {mask.dtype} {mask.shape}")

    S = P + R
    det = S[..., 0, 0] * S[..., 1, 1]
    det -= S[..., 0, 1] * S[..., 1, 0]
    positive = det > 0.0
    if not positive.all():
        if not positive[mask].all():
            raise ValueError("S = P + R must be positive definite on every detected slot")
        # A singular S on an undetected slot (e.g. P = R = 0, or NaN beliefs) is never used.
        det = np.where(positive, det, 1.0)
    # Closed-form 2 x 2 inverse: adj([[a, b], [c, d]]) = [[d, -b], [-c, a]].
    S_inv = np.swapaxes(S[..., ::-1, ::-1], -1, -2) * _ADJ_SIGN
    S_inv /= det[..., None, None]

    K = P @ S_inv  # (..., J, 2, 2) Kalman gain
    detected = mask[..., None]
    mu_new = np.where(detected, mu + (K @ (z - mu)[..., None])[..., 0], mu)
    # Joseph form (I - K) P (I - K)^T + K R K^T equals K R when H = I (see the module docstring).
    P_new = K @ R
    P_new += np.swapaxes(P_new, -1, -2)  # numpy buffers the overlapping transpose
    P_new *= 0.5
    return mu_new, np.where(detected[..., None], P_new, P)
