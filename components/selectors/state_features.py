"""Tracking features of a decision state, read from the observation alone (ours, issue 23).

The selector heads of the paper read phi_W(o), the features of the diffusion policy's encoder, trained to
denoise actions and never to tell the selector whether a target is in view. Under rule execution the learned
rows lose most of their regret at a few decisions that leave a tracked target for reacquire
(docs/experiments/c7_fp32_avx2.md, "Where the regret is"). These features say what that choice turns on, in
terms the robot has: how many targets it sees at this step, how long since each belief was last updated,
where the nearest belief lies, how much of its surroundings is still unseen. They come from the observation
the encoder reads (`components/world/observation.py`), so the same function serves demonstration states and
deployment.

Each slot's Kalman filter (F = H = I) adds Q to the covariance every step and an update shrinks it to about
the measurement variance R (R << Q), so a slot's x variance is about R + n Q_x after n steps without a
detection: ``n ~ std_x^2 / Q_x`` is the steps since it was last seen, and n < 1/2 means seen at this step.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from components.data.dataset import Demonstrations
from components.world.observation import Observation
from params.world import BeliefParams, SensorParams

__all__ = [
    "TRACKING_FEATURE_NAMES",
    "demonstration_tracking_features",
    "observation_tracking_features",
    "tracking_features",
]

TRACKING_FEATURE_NAMES = (
    "seen now (share of slots)",
    "valid beliefs (share of slots)",
    "seen in the observed frames (share of slots)",
    "steps since the freshest belief's update / steps to lost",
    "mean steps since update of the valid beliefs / steps to lost",
    "distance of the nearest valid belief / sensing radius",
    "valid beliefs inside the sensing sector (share of slots)",
    "unseen share of the crop's free space",
)
"""What each column of `tracking_features` is, in order."""

_FAR = 4.0
"""Cap of the nearest valid belief's distance (sensing radii), and its value when no belief is valid, so one
far belief does not dominate the standardized feature."""


def tracking_features(
    targets: np.ndarray,
    target_mask: np.ndarray,
    newest_map: np.ndarray,
    sensor: SensorParams,
    beliefs: BeliefParams,
) -> np.ndarray:
    """The `TRACKING_FEATURE_NAMES` of a batch of observation histories.

    Args:
        targets: (B, T_obs, J, F) target-slot features (`observation.target_features`), oldest frame first.
        target_mask: (B, T_obs, J) bool, valid slots.
        newest_map: (B, 4, S, S) the newest frame's map crop in [0, 1] (channel 0 seen free, 1 unseen
            free); the older frames' maps are not read.
        sensor: the sensor the features were made with (radius normalizes distances, the sector's angle).
        beliefs: the belief parameters (P0 normalizes stds, Q_x is the per-step variance growth).

    Returns:
        (B, len(TRACKING_FEATURE_NAMES)) float32.

    Raises:
        ValueError: shapes that do not agree.
    """
    if targets.ndim != 4 or target_mask.shape != targets.shape[:3] or newest_map.ndim != 4:
        raise ValueError(
            f"tracking_features: targets (B, T_obs, J, F), target_mask (B, T_obs, J) and newest_map "
            f"(B, 4, S, S) must agree, got {targets.shape}, {target_mask.shape}, {newest_map.shape}"
        )
    if len(newest_map) != len(targets):
        raise ValueError(
            f"tracking_features: newest_map {newest_map.shape} and targets {targets.shape} differ in B"
        )
    J = targets.shape[2]
    q_x = beliefs.Q_diag[0]
    lost_steps = beliefs.lost_std_px**2 / q_x
    # steps since each slot's last update, from its x std (module docstring), per frame
    std_x = targets[..., 5].astype(np.float64) * beliefs.P0_std_px[0]
    since = np.where(target_mask, std_x**2 / q_x, np.inf)
    seen = since < 0.5  # (B, T_obs, J)
    last_valid, last_since = target_mask[:, -1], since[:, -1]
    n_valid = last_valid.sum(axis=1)
    # a masked slot's inf is capped at the steps to lost: 1.0 when no belief is valid
    fresh = np.min(np.minimum(last_since, lost_steps), axis=1) / lost_steps
    mean_since = np.where(
        n_valid > 0,
        np.where(last_valid, np.minimum(last_since, lost_steps), 0.0).sum(axis=1)
        / np.maximum(n_valid, 1)
        / lost_steps,
        1.0,
    )
    dist = np.where(last_valid, targets[:, -1, :, 2], np.inf)
    nearest = np.minimum(dist.min(axis=1), _FAR)
    bearing = np.abs(np.arctan2(targets[:, -1, :, 3], targets[:, -1, :, 4]))
    in_sector = last_valid & (dist <= 1.0) & (bearing <= 0.5 * sensor.fov_rad)
    seen_free, unseen_free = newest_map[:, 0].mean(axis=(1, 2)), newest_map[:, 1].mean(axis=(1, 2))
    free = seen_free + unseen_free
    unseen_share = np.where(free > 0, unseen_free / np.maximum(free, 1e-12), 0.0)
    return np.stack(
        [
            seen[:, -1].sum(axis=1) / J,
            n_valid / J,
            seen.any(axis=1).sum(axis=1) / J,
            fresh,
            mean_since,
            nearest,
            in_sector.sum(axis=1) / J,
            unseen_share,
        ],
        axis=1,
    ).astype(np.float32)


def demonstration_tracking_features(
    demos: Demonstrations, rows: np.ndarray, sensor: SensorParams, beliefs: BeliefParams
) -> np.ndarray:
    """`tracking_features` of the observation histories ending at demonstration `rows` (the histories
    `PolicySamples` feeds the encoder), (len(rows), D) float32."""
    h = demos.history_rows(np.asarray(rows, dtype=np.int64))
    a = demos.arrays
    # the newest frame's map only: the older ones are not read
    newest_map = np.asarray(a["frames"][h[:, -1]], dtype=np.float32) / 255.0
    targets = np.asarray(a["targets"][h], dtype=np.float32)
    return tracking_features(
        targets, np.asarray(a["target_mask"][h], dtype=bool), newest_map, sensor, beliefs
    )


def observation_tracking_features(
    obs: Sequence[Observation], sensor: SensorParams, beliefs: BeliefParams
) -> np.ndarray:
    """`tracking_features` of a batch of deployment observations, (B, D) float32."""
    return tracking_features(
        np.stack([o.targets for o in obs]), np.stack([o.target_mask for o in obs]),
        np.stack([o.map[-1] for o in obs]), sensor, beliefs,
    )  # fmt: skip
