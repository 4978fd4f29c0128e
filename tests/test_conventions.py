"""Round trips and fixed points of every convention in `ffls.conventions`."""

import numpy as np
import pytest

from ffls import conventions as cv


def random_unit(n, seed=0):
    rng = np.random.default_rng(seed)
    return cv.normalize(rng.normal(size=(n, 3)))


def test_angle_between_is_exact_for_small_and_large_angles():
    a = np.array([1.0, 0.0, 0.0])
    for deg in (1e-6, 0.01, 1.0, 90.0, 179.99):
        b = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0])
        assert cv.angle_between_deg(a, b) == pytest.approx(deg, rel=1e-9, abs=1e-12)


def test_angles_round_trip_and_table1_meaning():
    theta, phi = np.meshgrid(np.arange(0, 80, 10.0), np.arange(0, 200, 20.0))
    d = cv.direction_from_angles(theta, phi)
    t2, p2 = cv.angles_from_direction(d)
    assert np.allclose(t2, theta)
    mask = theta > 0
    assert np.allclose(np.mod(p2[mask], 360), np.mod(phi[mask], 360))
    # φ = 0 points at the camera (+x), θ = 0 at the zenith (+z), φ = 90° to the camera's right (+y)
    assert np.allclose(cv.direction_from_angles(90, 0), [1, 0, 0])
    assert np.allclose(cv.direction_from_angles(90, 90), [0, 1, 0])
    assert np.allclose(cv.direction_from_angles(0, 123), [0, 0, 1])


def test_pixel_centre_convention():
    K = cv.intrinsic_matrix(830, 830, 319.5, 239.5)
    ray = cv.pixels_to_rays([[319.5, 239.5]], K)
    assert np.allclose(ray, [[0, 0, 1]])
    # a pixel to the right of and below the principal point looks right (+x) and down (+y)
    ray = cv.pixels_to_rays([[400.0, 300.0]], K)[0]
    assert ray[0] > 0 and ray[1] > 0


@pytest.mark.parametrize("distortion", [None, [-0.28, 0.07, 0.001, -0.0005, 0.0], [0.1, -0.02]])
def test_pixels_rays_round_trip(distortion):
    K = cv.intrinsic_matrix(535.0, 536.0, 320.1, 240.3)
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [640, 480], size=(500, 2))
    rays = cv.pixels_to_rays(uv, K, distortion)
    assert np.allclose(np.linalg.norm(rays, axis=1), 1)
    back = cv.rays_to_pixels(rays, K, distortion)
    assert np.max(np.abs(back - uv)) < 1e-6


def test_distortion_matches_opencv():
    import cv2

    K = cv.intrinsic_matrix(535.0, 536.0, 320.1, 240.3)
    dist = np.array([-0.28, 0.07, 0.001, -0.0005, 0.01])
    pts = random_unit(200, 3)
    pts[:, 2] = np.abs(pts[:, 2]) + 1.0
    ours = cv.rays_to_pixels(pts, K, dist)
    theirs, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    assert np.max(np.abs(ours - theirs.reshape(-1, 2))) < 1e-9


def _stage_centres():
    # four spheres on a tilted table 1.5 m in front of the camera
    rng = np.random.default_rng(5)
    local = np.array([[0.2, 0.2, 0], [-0.2, 0.2, 0], [-0.2, -0.2, 0], [0.2, -0.2, 0.0]])
    tilt = np.radians(-35)  # normal towards the camera and image-up
    R = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    return local @ R.T + [0.05, 0.1, 1.5] + rng.normal(scale=1e-3, size=(4, 3))


def test_stage_frame_properties():
    centres = _stage_centres()
    frame = cv.stage_frame_from_spheres(centres)
    A = frame.axes_camera
    assert np.allclose(A @ A.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(A) == pytest.approx(1.0)
    assert np.allclose(frame.origin_camera, centres.mean(axis=0))
    # z towards the camera's side of the plane; x towards the camera within the plane
    cam = frame.camera_center_stage
    assert cam[2] > 0 and cam[0] > 0 and abs(cam[1]) < 1e-9
    # y = z × x is the camera's right: the camera-frame +x axis has a positive stage y
    assert frame.directions_to_stage([1.0, 0.0, 0.0])[1] > 0.9
    # least-squares plane: the centres lie near z = 0
    assert np.max(np.abs(frame.points_to_stage(centres)[:, 2])) < 5e-3


def test_stage_frame_round_trips_and_dict():
    frame = cv.stage_frame_from_spheres(_stage_centres())
    p = random_unit(50, 2) * 3
    assert np.allclose(frame.points_to_camera(frame.points_to_stage(p)), p)
    assert np.allclose(frame.directions_to_camera(frame.directions_to_stage(p)), p)
    again = cv.StageFrame.from_dict(frame.to_dict())
    assert np.allclose(again.axes_camera, frame.axes_camera)
    assert np.allclose(again.origin_camera, frame.origin_camera)


def test_stage_frame_fallbacks():
    one = cv.stage_frame_from_spheres([[0.0, 0.0, 2.0]])
    assert np.allclose(one.axes_camera[2], [0, -1, 0])  # image-up
    up = cv.normalize([0.0, -1.0, -0.3])
    two = cv.stage_frame_from_spheres([[0.1, 0.0, 2.0], [-0.1, 0.0, 2.0]], up_camera=up)
    assert np.allclose(two.axes_camera[2], up)
    overhead = cv.stage_frame_from_spheres(
        [[0.1, 0.1, 2.0], [-0.1, 0.1, 2.0], [0.0, -0.1, 2.0]], origin_camera=[0, 0, 2.0])
    assert np.allclose(overhead.axes_camera[2], [0, 0, -1])
    assert np.allclose(overhead.axes_camera[0], [0, 1, 0])  # image-down


def test_latlong_convention_fixed_points():
    assert np.allclose(cv.latlong_to_direction(0.5, 0.5), [-1, 0, 0])  # centre faces away
    assert np.allclose(cv.latlong_to_direction(0.0, 0.5), [1, 0, 0])  # seam faces the camera
    assert np.allclose(cv.latlong_to_direction(0.75, 0.5), [0, 1, 0])  # camera right
    assert np.allclose(cv.latlong_to_direction(0.3, 0.0), [0, 0, 1])  # top row is the zenith


def test_latlong_round_trip():
    u, v = cv.latlong_texel_uv(64, 128)
    d = cv.latlong_to_direction(u, v)
    u2, v2 = cv.direction_to_latlong(d)
    assert np.allclose(u2, u) and np.allclose(v2, v)


def test_latlong_agrees_with_skylibs():
    from envmap import projections

    u, v = cv.latlong_texel_uv(16, 32)
    ours = cv.latlong_to_direction(u, v)
    x, y, z, _ = projections.latlong2world(u, v)
    theirs = cv.skylibs_to_stage(np.stack([x, y, z], axis=-1))
    assert np.allclose(ours, theirs, atol=1e-12)
    assert np.allclose(cv.stage_to_skylibs(cv.skylibs_to_stage(theirs)), theirs)


def test_rti_frame():
    # RTI: x right, y up, z towards the camera
    assert np.allclose(cv.camera_to_rti([0, -1.0, 0]), [0, 1, 0])
    assert np.allclose(cv.camera_to_rti([0, 0, -1.0]), [0, 0, 1])
    d = random_unit(10)
    assert np.allclose(cv.rti_to_camera(cv.camera_to_rti(d)), d)


def test_concentric_square_disc_round_trip_and_equal_area():
    rng = np.random.default_rng(0)
    s, t = rng.uniform(-1, 1, size=(2, 20000))
    a, b = cv.square_to_disc(s, t)
    assert np.all(a * a + b * b <= 1 + 1e-12)
    s2, t2 = cv.disc_to_square(a, b)
    assert np.allclose(s2, s) and np.allclose(t2, t)
    # equal-area: uniform square samples are uniform in the disc (quarter-area rings)
    r2 = a * a + b * b
    counts = np.histogram(r2, bins=4, range=(0, 1))[0]
    assert np.all(np.abs(counts / len(r2) - 0.25) < 0.02)


def test_disc_picture_orientation_and_round_trip():
    assert np.allclose(cv.direction_to_disc([0, 0, 1.0]), [0, 0])
    assert np.allclose(cv.direction_to_disc([0, 1.0, 0]), [1, 0])  # camera right → right
    assert np.allclose(cv.direction_to_disc([-1.0, 0, 0]), [0, 1])  # away from camera → up
    d = random_unit(1000, 7)
    d[:, 2] = np.abs(d[:, 2])
    assert np.allclose(cv.disc_to_direction(cv.direction_to_disc(d)), d, atol=1e-9)
    # equal area: the cap θ ≤ 60° (half the hemisphere's area) maps to r² ≤ 0.5
    edge = cv.direction_to_disc(cv.direction_from_angles(60.0, 33.0))
    assert np.sum(edge**2) == pytest.approx(0.5)


def test_tangent_basis_completes_a_right_handed_frame():
    rng = np.random.default_rng(3)
    dirs = cv.normalize(rng.standard_normal((200, 3)))
    dirs = np.vstack([dirs, np.eye(3), -np.eye(3), cv.normalize([[0.9, 0.1, 0.0]])])
    for d in dirs:
        e1, e2 = cv.tangent_basis(d)
        frame = np.stack([e1, e2, d])
        np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.cross(e1, e2), d, atol=1e-12)  # right-handed
    # The convention, written out: the x axis is the helper unless d is near it.
    e1, e2 = cv.tangent_basis([0.0, 0.0, 1.0])
    np.testing.assert_allclose([e1, e2], [[0, 1, 0], [-1, 0, 0]], atol=1e-15)
    e1, e2 = cv.tangent_basis([1.0, 0.0, 0.0])
    np.testing.assert_allclose([e1, e2], [[0, 0, 1], [0, -1, 0]], atol=1e-15)


def test_stage_plane_weights_leave_a_badly_measured_centre_out_of_the_plane():
    """Five centres on a plane, one pushed 12 mm along its line of sight (a far, small
    sphere's depth): unweighted, the plane tilts by tenths of a degree; weighted by the
    inverse variances, by what the weight lets through.  Equal weights are the default; bad
    weights are refused."""
    rng = np.random.default_rng(3)
    local = np.array([[0.25, 0.3, 0], [-0.25, 0.3, 0], [-0.25, -0.1, 0], [0.25, -0.1, 0],
                      [0.0, -0.1, 0.0]])
    tilt = np.radians(-45)
    R = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    centres = local @ R.T + [0.0, 0.05, 0.9]
    true_z = cv.stage_frame_from_spheres(centres).axes_camera[2]
    pushed = centres.copy()
    pushed[0] *= 1 + 0.012 / np.linalg.norm(pushed[0])
    flat = cv.stage_frame_from_spheres(pushed)
    tilt_flat = cv.angle_between_deg(flat.axes_camera[2], true_z)
    assert tilt_flat > 0.3
    w = np.array([0.01, 1.0, 1.0, 1.0, 1.0])
    weighted = cv.stage_frame_from_spheres(pushed, weights=w)
    # A hundredth of the others' weight: a few hundredths of the tilt.
    assert cv.angle_between_deg(weighted.axes_camera[2], true_z) < 0.05 * tilt_flat
    # The scene centre stays the plain mean; equal weights are the unweighted plane.
    np.testing.assert_allclose(weighted.origin_camera, pushed.mean(axis=0))
    same = cv.stage_frame_from_spheres(pushed, weights=np.full(5, 3.0))
    np.testing.assert_allclose(same.axes_camera, flat.axes_camera, atol=1e-12)
    noisy = centres + rng.normal(scale=1e-4, size=centres.shape)
    assert cv.angle_between_deg(
        cv.stage_frame_from_spheres(noisy, weights=rng.uniform(0.5, 1, 5)).axes_camera[2],
        true_z) < 0.05
    for bad in ([1.0, 1.0], [1.0, -1.0, 1.0, 1.0, 1.0], [np.nan] * 5, [0.0] * 5):
        with pytest.raises(ValueError):
            cv.stage_frame_from_spheres(pushed, weights=bad)
