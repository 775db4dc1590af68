"""Egocentric observation o_t of paper section III-A (the history o_{tau-T_obs+1:tau} of Algorithm 1 s1)).

One frame at step t [MD] (DESIGN.md section 4):

- map (4, S, S) float32: a crop_px x crop_px square around the robot, rotated so the heading points
  along +u, sampled down to S = map_px by nearest sampling at the centre of every S-grid pixel. Output
  pixel (row i, column j) shows the robot-frame point

      u = (j + 1/2) f - crop_px / 2   (forward, along the heading)
      v = (i + 1/2) f - crop_px / 2   (to the side theta + pi / 2, i.e. +y at theta = 0),  f = crop_px / S

  so at theta = 0 the crop is an axis-aligned cut of the map (column = +x, row = +y). Channels [MD]:
  0 seen free (free cells the sensor has seen up to this frame's step), 1 unseen free (free cells not
  seen yet: the frontier side); obstacle and off-map cells are 0 in both, so channels 0 + 1 are the
  plan's free space (the plan is known to the robot [MD][R], what is unknown is what it has seen),
  2 visit counts / their `visit_percentile` percentile over the nonzero counts, clipped to [0, 1],
  3 current field of view.
  "Seen" is the sensor's cell mask (`sensor.visible_cells`, accumulated by the env with the step each
  cell was first seen), so a past frame shows the seen mask of its own step. The two free channels come
  from one int32 grid (`first_seen_grid`): OBSTACLE (-1) on obstacles and off the map, the step a free
  cell was first seen, NEVER_SEEN for a free cell not seen yet; a frame of step t reads it once per pixel
  (seen free iff 0 <= value <= t, unseen free iff value > t).
  The FoV channel applies the sector rule of eq. (1) `eq:sensor_model` at each sample point itself:
  its bearing and distance from the robot are fixed in the egocentric frame, so the nearest ray and the
  distance are precomputed per pixel (`crop_geometry`) and a frame costs one comparison with the ray
  lengths. (The sensor's own cell mask uses the robot's cell centre as origin, see `sensor.py`; the two
  differ by at most 0.71 px.)
- targets (J, F = 7) float32 per slot: robot-frame (dx, dy) / radius_px, distance / radius_px, sin and
  cos of the bearing in the robot frame, std x / P0 std x and std y / P0 std y (world axes). A slot is
  masked (False) when the target was never detected or its belief is lost (sqrt of the larger eigenvalue
  of Sigma > lost_std_px) [MD]; masked slots have all-zero features.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from params.world import BeliefParams, ObservationParams, SensorParams

__all__ = [
    "TARGET_FEATURES",
    "CropGeometry",
    "Observation",
    "crop_geometry",
    "NEVER_SEEN",
    "OBSTACLE",
    "crop_pad",
    "first_seen_grid",
    "render_map",
    "target_features",
    "visit_scale",
]

TARGET_FEATURES = 7
"""F: features per target slot (dx, dy, distance, sin, cos, std x, std y)."""

OBSTACLE = -1
"""`first_seen_grid` value of an obstacle or off-map cell."""
NEVER_SEEN = int(np.iinfo(np.int32).max)
"""`first_seen_grid` value of a free cell not seen yet (above every step of an episode)."""


@dataclass(frozen=True)
class Observation:
    """The T_obs-frame history the encoder reads (oldest frame first)."""

    map: np.ndarray
    """(T_obs, 4, S, S) float32 in [0, 1]: seen free, unseen free, normalized visits, current FoV."""
    targets: np.ndarray
    """(T_obs, J, F) float32 target-slot features, zero where masked."""
    target_mask: np.ndarray
    """(T_obs, J) bool, True = valid slot (detected at least once and not lost)."""

    def __post_init__(self) -> None:
        m, x, k = self.map, self.targets, self.target_mask
        if m.dtype != np.float32 or m.ndim != 4 or m.shape[1] != 4 or m.shape[2] != m.shape[3]:
            raise ValueError(f"map must be float32 (T_obs, 4, S, S), got {m.dtype} {m.shape}")
        if x.dtype != np.float32 or x.ndim != 3 or x.shape[0] != m.shape[0] or x.shape[2] != TARGET_FEATURES:
            raise ValueError(
                f"targets must be float32 ({m.shape[0]}, J, {TARGET_FEATURES}), got {x.dtype} {x.shape}"
            )
        if k.dtype != np.bool_ or k.shape != x.shape[:2]:
            raise ValueError(f"target_mask must be bool {x.shape[:2]}, got {k.dtype} {k.shape}")


@dataclass(frozen=True)
class CropGeometry:
    """Sampling pattern of the egocentric crop, precomputed once per environment (read-only arrays)."""

    map_px: int
    """S, output side, px."""
    u: np.ndarray
    """(S * S,) float64 px, forward robot-frame offset of each output pixel (row-major)."""
    v: np.ndarray
    """(S * S,) float64 px, sideways robot-frame offset (towards theta + pi / 2)."""
    fov_ray: np.ndarray
    """(S * S,) int64, ray nearest each pixel's bearing (0 outside the sector)."""
    fov_dist: np.ndarray
    """(S * S,) float64 px, distance of each pixel from the robot; +inf outside the sector or radius."""


def crop_pad(p: ObservationParams) -> int:
    """Obstacle border, cells, a padded grid needs so that every crop sample stays inside it.

    Args:
        p: observation parameters.

    Returns:
        ceil(crop_px / sqrt(2)) + 2 (half the diagonal of the rotated crop, plus the robot's cell).
    """
    return math.ceil(p.crop_px / math.sqrt(2.0)) + 2


def crop_geometry(p: ObservationParams, sensor: SensorParams) -> CropGeometry:
    """Robot-frame offsets, nearest rays and distances of every output pixel.

    Args:
        p: observation parameters (crop_px, map_px).
        sensor: sensor parameters (radius_px, fov_rad, n_rays) for the FoV channel.

    Returns:
        The crop geometry.
    """
    S = p.map_px
    f = p.crop_px / S
    centres = (np.arange(S) + 0.5) * f - 0.5 * p.crop_px
    v, u = np.meshgrid(centres, centres, indexing="ij")
    u, v = u.ravel(), v.ravel()
    d = np.hypot(u, v)
    bearing = np.arctan2(v, u)
    half = 0.5 * sensor.fov_rad
    inside = (np.abs(bearing) <= half) & (d <= sensor.radius_px)
    ray = np.clip(np.rint((bearing + half) * ((sensor.n_rays - 1) / sensor.fov_rad)), 0, sensor.n_rays - 1)
    geom = CropGeometry(
        map_px=S,
        u=u,
        v=v,
        fov_ray=np.where(inside, ray, 0).astype(np.int64),
        fov_dist=np.where(inside, d, np.inf),
    )
    for a in (geom.u, geom.v, geom.fov_ray, geom.fov_dist):
        a.setflags(write=False)
    return geom


def visit_scale(hist: np.ndarray, q: float) -> float:
    """The q-th percentile (numpy's linear method) of the nonzero visit counts, from their histogram.

    Args:
        hist: (C,) int, hist[c] = number of cells visited exactly c times (hist[0] is ignored).
        q: percentile in (0, 100].

    Returns:
        The percentile of the counts (>= 1), or 1.0 when no cell has been visited.
    """
    h = np.asarray(hist)[1:]
    n = int(h.sum())
    if n == 0:
        return 1.0
    cum = np.cumsum(h)
    pos = (n - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, n - 1)
    v_lo, v_hi = np.searchsorted(cum, [lo, hi], side="right") + 1
    return float(v_lo + (pos - lo) * (v_hi - v_lo))


def first_seen_grid(free_pad: np.ndarray) -> np.ndarray:
    """The first-seen grid before anything is seen: NEVER_SEEN on free cells, OBSTACLE elsewhere.

    Args:
        free_pad: (Hp, Wp) bool, the free grid with its obstacle border.

    Returns:
        (Hp, Wp) int32, writable; the env writes the step each free cell is first seen into it.
    """
    if free_pad.dtype != np.bool_ or free_pad.ndim != 2:
        raise ValueError(f"free_pad must be a 2-D bool grid, got {free_pad.dtype} {free_pad.shape}")
    return np.where(free_pad, np.int32(NEVER_SEEN), np.int32(OBSTACLE))


def render_map(
    first_seen_pad: np.ndarray,
    t: int,
    visits_pad: np.ndarray,
    pad: int,
    pose: np.ndarray,
    ray_lengths: np.ndarray,
    scale: float,
    geom: CropGeometry,
) -> np.ndarray:
    """One egocentric map frame (see the module docstring for the sampling and the channels).

    Args:
        first_seen_pad: (Hp, Wp) int32 on the padded grid (obstacle border of ``pad`` cells): OBSTACLE,
            the step a free cell was first seen, or NEVER_SEEN (`first_seen_grid`).
        t: the frame's step >= 0; a free cell counts as seen iff it was first seen at a step <= t.
        visits_pad: (Hp, Wp) float32 visit counts on the same padded grid.
        pad: border width, cells, >= `crop_pad`.
        pose: (3,) (x px, y px, theta rad) in unpadded map coordinates.
        ray_lengths: (n_rays,) px occluding ray lengths at this pose (`sensor.cast_rays`).
        scale: visit normalizer (`visit_scale`), > 0.
        geom: the crop geometry.

    Returns:
        (4, S, S) float32 frame.
    """
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x = pose[0] + pad
    y = pose[1] + pad
    col = (x + c * geom.u - s * geom.v).astype(np.int64)  # > 0, so truncation is floor
    row = (y + s * geom.u + c * geom.v).astype(np.int64)
    idx = row * first_seen_pad.shape[1] + col
    S = geom.map_px
    out = np.empty((4, S * S), dtype=np.float32)
    first = first_seen_pad.reshape(-1)[idx]
    # seen free: 0 <= first <= t, one unsigned comparison (OBSTACLE = -1 wraps to 2^32 - 1 > t);
    # unseen free: first > t (OBSTACLE is below every t, NEVER_SEEN above).
    np.less_equal(first.view(np.uint32), t, out=out[0], casting="unsafe")
    np.greater(first, t, out=out[1], casting="unsafe")
    np.multiply(visits_pad.reshape(-1)[idx], np.float32(1.0 / scale), out=out[2])
    np.minimum(out[2], 1.0, out=out[2])
    out[3] = geom.fov_dist < ray_lengths[geom.fov_ray]
    return out.reshape(4, S, S)


def target_features(
    mu: np.ndarray,
    Sigma: np.ndarray,
    pose: np.ndarray,
    ever_detected: np.ndarray,
    sensor: SensorParams,
    beliefs: BeliefParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Target-slot features and validity mask of one frame (see the module docstring).

    Args:
        mu: (J, 2) px belief means.
        Sigma: (J, 2, 2) px^2 belief covariances.
        pose: (3,) (x px, y px, theta rad) robot pose.
        ever_detected: (J,) bool, slot detected at least once up to this step.
        sensor: sensor parameters (radius_px normalizes distances).
        beliefs: belief parameters (P0_std_px normalizes stds, lost_std_px masks).

    Returns:
        (features (J, F) float32, mask (J,) bool).
    """
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rx, ry = mu[:, 0] - pose[0], mu[:, 1] - pose[1]
    fx, fy = c * rx + s * ry, -s * rx + c * ry
    dist = np.hypot(fx, fy)
    bearing = np.arctan2(fy, fx)
    a, b, d = Sigma[:, 0, 0], Sigma[:, 0, 1], Sigma[:, 1, 1]
    lam_max = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b)
    mask = ever_detected & (np.sqrt(lam_max) <= beliefs.lost_std_px)
    R = sensor.radius_px
    feat = np.stack(
        [
            fx / R,
            fy / R,
            dist / R,
            np.sin(bearing),
            np.cos(bearing),
            np.sqrt(a) / beliefs.P0_std_px[0],
            np.sqrt(d) / beliefs.P0_std_px[1],
        ],
        axis=1,
    ).astype(np.float32)
    feat[~mask] = 0.0
    return feat, mask
