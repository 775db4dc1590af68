"""Field-of-view sensor, eq. (1) `eq:sensor_model` (components/world/sensor.py).

Cases: sector geometry (a point behind a wall is not detected, one in the open sector is, one outside the
angle or beyond the radius is not); ray lengths against a wall at a known distance; the visible-cell mask
equals `in_fov` at every cell centre (the fast table path against the point rule, checked cell by cell);
measurement noise statistics; invalid sensor params rejected when the world params load.
"""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest

from components.world.sensor import in_fov, measure, measurement_cov, visible_region
from params.world import SensorParams, WorldParams


def _room_with_wall() -> np.ndarray:
    """300 x 400 open room with a wall at columns 200..209, rows 100..199 (a screen to hide behind)."""
    free = np.ones((300, 400), dtype=bool)
    free[100:200, 200:210] = False
    return free


POSE = np.array([100.5, 150.5, 0.0])  # facing +x, towards the wall 100 px ahead


@pytest.mark.parametrize(
    ("point", "visible", "why"),
    [
        ((150.0, 150.0), True, "open sector, in front of the wall"),
        ((250.0, 150.0), False, "behind the wall"),
        ((100.5, 250.0), False, "outside the opening angle (90 deg to the side)"),
        ((30.0, 150.5), False, "behind the robot"),
        (
            (100.5 + 190 * math.cos(0.49), 150.5 - 190 * math.sin(0.49)),
            True,
            "near the edge, past the wall's end",
        ),
        ((100.5 + 190 * math.cos(0.55), 150.5 - 190 * math.sin(0.55)), False, "just outside the half angle"),
    ],
)
def test_sector_geometry(point, visible, why):
    p = SensorParams()
    lengths, _ = visible_region(_room_with_wall(), POSE, p)
    assert bool(in_fov(np.array([point]), POSE, lengths, p)[0]) is visible, why


def test_point_beyond_radius_is_not_visible():
    p = SensorParams(radius_px=50.0)
    free = np.ones((200, 200), dtype=bool)
    pose = np.array([20.5, 100.5, 0.0])
    lengths, _ = visible_region(free, pose, p)
    got = in_fov(np.array([[60.5, 100.5], [80.5, 100.5], [np.nan, np.nan]]), pose, lengths, p)
    np.testing.assert_array_equal(got, [True, False, False])


def test_ray_lengths_stop_at_the_wall():
    p = SensorParams()
    lengths, _ = visible_region(_room_with_wall(), POSE, p)
    centre = p.n_rays // 2
    # the wall face is at x = 200, 99.5 px from the origin cell centre: the first blocked sample is at 100 px
    assert lengths[centre] == pytest.approx(100.0, abs=p.ray_step_px)
    # the outermost rays miss the wall (it spans +-49.5 px at 100 px, i.e. +-0.46 rad) and run to the radius
    assert lengths[0] == p.radius_px and lengths[-1] == p.radius_px


def test_open_space_rays_run_to_the_radius():
    p = SensorParams()
    lengths, mask = visible_region(np.ones((500, 500), dtype=bool), np.array([250.2, 250.7, 1.0]), p)
    np.testing.assert_array_equal(lengths, np.full(p.n_rays, p.radius_px))
    # sector area r^2 fov / 2 in cells, up to the rim
    assert mask.sum() == pytest.approx(0.5 * p.radius_px**2 * p.fov_rad, rel=0.03)


@pytest.mark.parametrize(
    ("pose", "fov"),
    [
        ((100.5, 150.5, 0.0), 1.0),
        ((160.3, 120.9, 0.8), 1.0),
        ((120.0, 60.0, -2.9), 2.5),
        ((180.7, 250.2, 3.1), 2 * math.pi),
        ((30.0, 30.0, -0.7), 0.3),
    ],
)
def test_mask_is_in_fov_at_every_cell_centre(pose, fov):
    p = SensorParams(fov_rad=fov)
    free = _room_with_wall()
    pose = np.array(pose)
    lengths, mask = visible_region(free, pose, p)
    rows, cols = np.mgrid[0 : free.shape[0], 0 : free.shape[1]]
    centres = np.stack([cols.ravel() + 0.5, rows.ravel() + 0.5], axis=1)
    want = in_fov(centres, pose, lengths, p).reshape(free.shape)
    np.testing.assert_array_equal(mask, want)
    assert mask.sum() > 100


def test_full_circle_sees_all_around_in_open_space():
    p = SensorParams(fov_rad=2 * math.pi, radius_px=60.0)
    free = np.ones((200, 200), dtype=bool)
    pose = np.array([100.5, 100.5, 0.3])
    lengths, _ = visible_region(free, pose, p)
    ang = np.linspace(-math.pi, math.pi, 37)
    pts = pose[:2] + 50.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    assert in_fov(pts, pose, lengths, p).all()


def test_measurement_noise_statistics():
    p = SensorParams(meas_std_px=(0.5, 2.0))
    y = np.tile([[10.0, 20.0]], (200_000, 1))
    z = measure(y, p, np.random.default_rng(0))
    np.testing.assert_allclose(z.mean(axis=0), [10.0, 20.0], atol=0.02)
    np.testing.assert_allclose(z.std(axis=0), [0.5, 2.0], rtol=0.01)
    np.testing.assert_array_equal(measurement_cov(p), np.diag([0.25, 4.0]))


def test_measure_is_reproducible_and_does_not_mutate():
    p = SensorParams()
    y = np.array([[1.0, 2.0], [3.0, 4.0]])
    a = measure(y, p, np.random.default_rng(7))
    b = measure(y, p, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(y, [[1.0, 2.0], [3.0, 4.0]])


@pytest.mark.parametrize(
    "sensor",
    [
        {"fov_rad": 2 * math.pi + 0.01},
        {"fov_rad": 0.0},
        {"meas_std_px": (-0.1, 0.05)},
        {"meas_std_px": (0.05, -1e-9)},
        {"n_rays": 10},
        {"radius_px": -5.0},
    ],
)
def test_invalid_sensor_params_rejected_at_load(sensor):
    with pytest.raises(pydantic.ValidationError):
        WorldParams.model_validate({"sensor": sensor})


def test_valid_sensor_params_load():
    w = WorldParams.model_validate({"sensor": {"fov_rad": 2 * math.pi, "meas_std_px": (0.0, 0.0)}})
    assert w.sensor.fov_rad == 2 * math.pi
