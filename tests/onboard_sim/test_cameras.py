"""Descent cameras: intrinsics and mounting, the reflectance against its closed form on flat
ground, cast shadows against the closed form, exposure noise statistics, low-Sun shadows in
rendered frames, the camera pair's failures and determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard_sim.cameras import (
    R_B_FROM_C,
    CameraConfig,
    CameraIntrinsics,
    LdsCameraConfig,
    LdsCameras,
    TerrainScene,
    cast_shadow_lit,
    expose,
    look_down_pose,
)
from onboard_sim.terrain import default_site, flat_terrain

from groundops._bench_cameras import sun_vector, trial_terrain


@pytest.fixture(scope="module")
def terrain():
    return trial_terrain(2)


def test_intrinsics_pinhole_closed_form() -> None:
    """f = (w/2) / tan(FOV/2); the centre ray is the boresight, the edge rays are FOV/2 off;
    rays are unit vectors; a scaled sensor keeps the field of view."""
    c = CameraIntrinsics()
    assert c.f_px == pytest.approx(256.0 / math.tan(math.radians(30.0)))
    r = c.rays_C()
    assert r.shape == (512, 512, 3)
    assert np.allclose(np.linalg.norm(r, axis=-1), 1.0, atol=1e-6)
    mid = r[255:257, 255:257].mean(axis=(0, 1))
    assert np.allclose(mid / np.linalg.norm(mid), (0, 0, 1), atol=1e-6)
    edge = 0.5 * (r[255, 0] + r[256, 0])
    ang = math.degrees(math.acos(edge[2] / np.linalg.norm(edge)))
    assert ang == pytest.approx(30.0 - math.degrees(math.atan(0.5 / c.f_px)), abs=0.05)
    assert c.scaled(128).f_px == pytest.approx(c.f_px / 4.0)


def test_mounting_looks_down_the_thrust_axis_and_is_right_handed() -> None:
    """Camera z (boresight) = −Z_B, x = +X_B, y = −Y_B: a proper rotation; the two cameras
    sit on the lower deck, away from the LLRFs (+Y)."""
    R = np.array(R_B_FROM_C)
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R[:, 2], (0, 0, -1))
    cams = LdsCameraConfig().cameras
    assert [c.name for c in cams] == ["LDS1", "LDS2"]
    assert all(c.position_B_m[2] < 0 and c.position_B_m[1] < 0 for c in cams)


@pytest.mark.parametrize("el", [5.0, 15.0, 40.0])
def test_flat_ground_radiance_is_the_lunar_lambert_closed_form(el: float) -> None:
    """On the flat datum, the centre pixel of a nadir view has
    I = A [(1 − L) μ0 + 2 L μ0 / (μ0 + 1)] + 0.01 A, μ0 = sin(el), L = 1 − 0.0075 (90° − el)."""
    terr = flat_terrain(default_site())
    scene = TerrainScene(terr, sun_vector(el), albedo=0.12, albedo_variation=0.0)
    intr = CameraIntrinsics(65, 65, 60.0)
    img = scene.render(np.array([0.0, 0.0, 50.0]), look_down_pose(None), intr.rays_C(),
                       intr.f_px)
    mu0 = math.sin(math.radians(el))
    lw = 1.0 - 0.0075 * (90.0 - el)
    expect = 0.12 * ((1 - lw) * mu0 + 2 * lw * mu0 / (mu0 + 1.0)) + 0.0012
    assert float(img[32, 32]) == pytest.approx(expect, rel=2e-3)
    # brighter towards the Sun's side of the image? The Lommel-Seeliger part grows as the
    # emission angle grows (μ smaller), so off-nadir pixels are brighter than the centre
    assert float(img[0, 0]) > float(img[32, 32])


def test_cast_shadow_of_a_wall_has_the_closed_form_length() -> None:
    """A 1 m wall on flat ground, Sun 10° up, shining along the grid x axis: the shadow behind
    the wall is 1 / tan 10° = 5.67 m long (±1 cell); in front of it everything is lit; with the
    Sun along the diagonal the shadow length is the same along the diagonal."""
    sp = 0.1
    h = np.zeros((201, 401), np.float32)
    h[:, 100:102] = 1.0
    lit = cast_shadow_lit(h, sp, (math.cos(math.radians(10)) * -1.0, 0.0,
                                  math.sin(math.radians(10))))
    # Sun towards −x: light travels +x, the shadow is at x > wall
    row = lit[100]
    dark = np.where(row[102:] < 0.5)[0]
    length = (dark.max() + 1) * sp
    assert length == pytest.approx(1.0 / math.tan(math.radians(10.0)), abs=2 * sp)
    assert np.all(row[:100] > 0.99)
    # diagonal Sun
    hd = np.zeros((301, 301), np.float32)
    yy, xx = np.mgrid[0:301, 0:301]
    hd[(xx - 100) ** 2 + (yy - 100) ** 2 <= 9] = 1.0           # a 1 m post, radius 0.3 m
    c = math.cos(math.radians(10)) / math.sqrt(2)
    litd = cast_shadow_lit(hd, sp, (-c, -c, math.sin(math.radians(10))))
    diag = np.array([litd[100 + k, 100 + k] for k in range(0, 100)])
    far = np.where(diag < 0.5)[0].max() * sp * math.sqrt(2)
    assert far == pytest.approx(1.0 / math.tan(math.radians(10.0)) + 0.3, abs=0.4)


def test_exposure_fills_the_well_and_noise_is_shot_plus_read() -> None:
    """A uniform scene: automatic exposure puts it at 80 % of 255 DN; the DN standard deviation
    is √(signal + read²) in DN (no blur correlation check: σ measured on the unblurred
    variance, which the blur leaves for a uniform field) within 10 %."""
    cam = CameraConfig("T", (0, 0, 0), CameraIntrinsics(256, 256), blur_sigma_px=0.0)
    rad = np.full((256, 256), 0.05, np.float32)
    img, k = expose(rad, cam, np.random.default_rng(0))
    sig_e = 0.8 * cam.full_well_e
    assert float(img.mean()) == pytest.approx(0.8 * 255, abs=0.5)
    sd_dn = math.sqrt(sig_e + cam.read_noise_e ** 2) * 255 / cam.full_well_e
    assert float(img.std()) == pytest.approx(sd_dn, rel=0.1)
    assert k == pytest.approx(sig_e / 0.05)


def test_low_sun_gives_long_shadows(terrain) -> None:
    """The same view at 5° and 30° of Sun: many more shadowed (near-black) pixels at 5°; the
    shadows fall away from the Sun."""
    intr = CameraIntrinsics(256, 256, 60.0)
    rays = intr.rays_C()
    fr = []
    for el in (5.0, 30.0):
        scene = TerrainScene(terrain, sun_vector(el, 90.0), seed=2)
        rad = scene.render(np.array([0.0, 0.0, 40.0]), look_down_pose(None), rays, intr.f_px)
        fr.append(float(np.mean(rad < 0.1 * np.median(rad))))
    assert fr[0] > 5 * fr[1] and fr[0] > 0.03


def test_camera_pair_failure_cache_and_determinism(terrain) -> None:
    """A failed camera delivers nothing while the other does; an image is rendered once per
    sample and camera; the same seed gives the same pixels; both cameras look down."""
    def make(seed: int) -> LdsCameras:
        return LdsCameras(LdsCameraConfig(sun_elevation_deg=12.0, cameras=tuple(
            CameraConfig(c.name, c.position_B_m, CameraIntrinsics(128, 128))
            for c in LdsCameraConfig().cameras)), terrain, 1_797_120_000_000_000_000,
            np.random.default_rng(seed))

    cams = make(1)
    site = terrain.site
    r_M = np.array(site.M_from_map(3.0, -2.0, site.elevation_m + 30.0))
    # body axes in M: +Z_B up, +X_B east
    C_MB = np.column_stack([site.east_M, site.north_M, site.up_M])
    cams.set_failed(1)
    fr = cams.snapshot(0, r_M, C_MB)
    assert fr.capture(1) is None
    a = fr.capture(2)
    assert a is not None and a.image.shape == (128, 128) and a.camera == 2
    assert fr.capture(2) is a and cams.frames_rendered == [0, 1]
    assert cams.scene is not None and cams.scene.sun_elevation_deg == pytest.approx(12.0)
    for p in fr.poses:
        assert p.R_enu_from_cam[2, 2] == pytest.approx(-1.0, abs=2e-3)      # boresight down
        assert p.pos_enu[2] == pytest.approx(30.0 - 0.6, abs=0.05)
    b = make(1).snapshot(0, r_M, C_MB).capture(2)
    assert np.array_equal(a.image, b.image)
    with pytest.raises(ValueError, match="1 or 2"):
        cams.set_failed(3)
