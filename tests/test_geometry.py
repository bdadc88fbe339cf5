"""Camera geometry against its axioms. Frames: camera = OpenCV optical (x right, y down, z
forward), base = robot base (z up); metres; pixel centres at integer (u, v)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stagecraft_cli.ground import geometry as geo
from stagecraft_cli.ground.calibration import quaternion_matrix

finite = st.floats(-1.0, 1.0, allow_nan=False)


def look_at(eye, target) -> np.ndarray:
    """base_T_camera of an OpenCV camera at ``eye`` looking at ``target`` (base z up)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def random_transform(rng) -> np.ndarray:
    q = rng.normal(size=4)
    T = np.eye(4)
    T[:3, :3] = quaternion_matrix(q)
    T[:3, 3] = rng.normal(size=3)
    return T


@settings(max_examples=60, deadline=None)
@given(fx=st.floats(50, 2000), fy=st.floats(50, 2000), cx=st.floats(0, 1000),
       cy=st.floats(0, 1000), x=finite, y=finite, z=st.floats(0.05, 10.0))
def test_project_then_deproject_round_trips(fx, fy, cx, cy, x, y, z):
    K = geo.intrinsics_matrix(fx, fy, cx, cy)
    p_camera = np.array([[x, y, z]])
    uv = geo.project(K, p_camera)
    back = geo.deproject(K, uv, np.array([z]))
    assert np.allclose(back, p_camera, atol=1e-9 * max(1.0, z))


def test_principal_point_is_on_the_optical_axis_and_pixel_centres_are_integers():
    K = geo.intrinsics_matrix(500.0, 500.0, 319.5, 239.5)  # a 640x480 image, centred
    p = geo.deproject(K, np.array([[319.5, 239.5]]), np.array([2.0]))
    assert np.allclose(p, [[0.0, 0.0, 2.0]])
    # the pixel in column 0, row 0 has its centre at (0, 0): left of and above the axis
    p00 = geo.deproject(K, np.array([[0.0, 0.0]]), np.array([1.0]))[0]
    assert p00[0] == pytest.approx(-319.5 / 500) and p00[1] == pytest.approx(-239.5 / 500)


def test_transform_axioms():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a_T_b, b_T_c = random_transform(rng), random_transform(rng)
        p_c = rng.normal(size=(5, 3))
        # inverse undoes, composition composes
        p_b = geo.transform_points(b_T_c, p_c)
        assert np.allclose(geo.transform_points(geo.invert_transform(b_T_c), p_b), p_c)
        assert np.allclose(geo.transform_points(a_T_b @ b_T_c, p_c),
                           geo.transform_points(a_T_b, p_b))
        assert np.allclose(b_T_c @ geo.invert_transform(b_T_c), np.eye(4))
        # distances are kept
        assert math.dist(*p_c[:2]) == pytest.approx(math.dist(*p_b[:2]))


def table_scene(w=160, h=120, f=150.0, eye=(0.9, 0.0, 0.6), target=(0.4, 0.0, 0.0)):
    """Depth of the plane z = 0 (base) seen by a camera looking down at it."""
    K = geo.intrinsics_matrix(f, f, (w - 1) / 2, (h - 1) / 2)
    base_T_camera = look_at(eye, target)
    vv, uu = np.mgrid[0:h, 0:w]
    rays = np.stack([(uu - K[0, 2]) / f, (vv - K[1, 2]) / f, np.ones_like(uu, float)], -1)
    R, t = base_T_camera[:3, :3], base_T_camera[:3, 3]
    dz = rays @ R[2]  # base z component per unit of optical depth
    depth = np.where(dz < 0, -t[2] / np.where(dz < 0, dz, -1), 0.0)
    return K, base_T_camera, depth.astype(np.float64)


def test_a_known_plane_deprojects_onto_itself():
    K, base_T_camera, depth = table_scene()
    mask = np.ones(depth.shape, bool)
    p_camera, uv = geo.mask_points_camera(K, depth, mask)
    p_base = geo.transform_points(base_T_camera, p_camera)
    assert len(p_base) == depth.size
    assert np.abs(p_base[:, 2]).max() < 1e-9
    n, d = geo.fit_plane_ransac(p_base)
    assert np.allclose(n, [0, 0, 1], atol=1e-6) and abs(d) < 1e-6


def test_invalid_depth_is_never_used():
    K, _, depth = table_scene()
    depth[:10] = 0.0
    depth[10:20] = np.nan
    depth[20:25] = -1.0
    p, uv = geo.mask_points_camera(K, depth, np.ones(depth.shape, bool))
    assert len(p) == depth.shape[1] * (depth.shape[0] - 25)
    assert uv[:, 1].min() == 25


def test_outliers_far_behind_the_object_are_rejected():
    rng = np.random.default_rng(1)
    obj = rng.normal([0.0, 0.0, 1.0], 0.01, size=(500, 3))
    bleed = rng.normal([0.0, 0.0, 1.4], 0.01, size=(30, 3))  # mask edge on the background
    keep = geo.reject_outliers(np.vstack([obj, bleed]))
    assert keep[:500].mean() > 0.98 and not keep[500:].any()


def box_points(centre, half, yaw, step=0.002):
    """The top face and one side face (x-) of a box: what a camera in front and above sees."""
    cx, cy, h = centre[0], centre[1], 2 * half[2]
    xs = np.arange(-half[0], half[0] + 1e-9, step)
    ys = np.arange(-half[1], half[1] + 1e-9, step)
    zs = np.arange(0, h + 1e-9, step)
    top = np.array([(x, y, h) for x in xs for y in ys])
    side = np.array([(-half[0], y, z) for y in ys for z in zs])
    local = np.vstack([top, side, side])  # the side face denser, as it is seen nearer
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return local @ R.T + [cx, cy, 0.0]


def test_grasp_is_the_footprint_centre_on_top_even_with_side_faces_seen():
    pts = box_points((0.5, -0.1), (0.06, 0.02, 0.03), yaw=0.4)
    g = geo.estimate_grasp(pts)
    assert math.dist(g.position[:2], (0.5, -0.1)) < 0.002
    assert g.position[2] == pytest.approx(0.06, abs=1e-9)
    # the plain mean is pulled toward the seen side
    assert math.dist(g.centroid[:2], (0.5, -0.1)) > 0.01
    assert abs(geo.wrap_axis(g.yaw - 0.4)) < 0.05  # major axis along the box's length
    assert abs(geo.wrap_axis(g.grasp_yaw - (0.4 + math.pi / 2))) < 0.05
    assert g.yaw_defined
    assert g.extent[0] == pytest.approx(0.12, abs=0.006)
    assert g.extent[1] == pytest.approx(0.04, abs=0.004)
    assert g.extent[2] == pytest.approx(0.06, abs=0.004)


def test_round_footprint_has_no_yaw_and_square_one_has_its_edge():
    t = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    r = np.sqrt(np.linspace(0, 1, 400))
    disc = np.stack([0.04 * r * np.cos(t * 37), 0.04 * r * np.sin(t * 37)], 1)
    assert geo.footprint_axes(disc)[2] is False
    g = np.mgrid[-1:1:40j, -1:1:40j].reshape(2, -1).T * 0.03
    yaw = 0.3
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    edge_yaw, _, defined = geo.footprint_axes(g @ R.T)
    assert defined
    # a square's edges: yaw or yaw + pi/2
    assert min(abs(geo.wrap_axis(edge_yaw - yaw)),
               abs(geo.wrap_axis(edge_yaw - yaw - math.pi / 2))) < 0.03


@settings(max_examples=50, deadline=None)
@given(st.floats(-10, 10, allow_nan=False))
def test_wrap_axis_is_an_axis(angle):
    a = geo.wrap_axis(angle)
    assert -math.pi / 2 < a <= math.pi / 2 + 1e-12
    assert geo.wrap_axis(angle + math.pi) == pytest.approx(a, abs=1e-9)
    assert math.sin(2 * a) == pytest.approx(math.sin(2 * angle), abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.floats(-math.pi, math.pi))
def test_top_down_quaternion_points_down_and_closes_along_yaw(yaw):
    R = quaternion_matrix(geo.yaw_quaternion_top_down(yaw))
    assert np.allclose(R[:, 2], [0, 0, -1], atol=1e-9)
    assert np.allclose(R[:, 0], [math.cos(yaw), math.sin(yaw), 0], atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_plane_fit_ignores_objects_on_the_table():
    rng = np.random.default_rng(2)
    table = np.column_stack([rng.uniform(0, 1, 800), rng.uniform(-0.5, 0.5, 800),
                             rng.normal(0.02, 0.001, 800)])
    objects = np.column_stack([rng.uniform(0, 1, 300), rng.uniform(-0.5, 0.5, 300),
                               rng.uniform(0.05, 0.3, 300)])
    n, d = geo.fit_plane_ransac(np.vstack([table, objects]))
    assert n[2] > 0.999 and -d == pytest.approx(0.02, abs=0.002)


def test_undistortion_is_identity_without_coefficients_and_inverts_distortion():
    import cv2

    K = geo.intrinsics_matrix(400.0, 400.0, 320.0, 240.0)
    uv = np.array([[10.0, 20.0], [600.0, 400.0], [320.0, 240.0]])
    assert np.array_equal(geo.undistort_uv(K, [], uv), uv)
    d = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
    rays = np.column_stack([(uv[:, 0] - 320.0) / 400.0, (uv[:, 1] - 240.0) / 400.0, np.ones(3)])
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, d)
    back = geo.undistort_uv(K, d, distorted.reshape(-1, 2))
    assert np.allclose(back, uv, atol=0.05)


def test_quaternion_and_matrix_convert_both_ways():
    from stagecraft_cli.ground.calibration import matrix_quaternion

    rng = np.random.default_rng(5)
    for _ in range(50):
        R = quaternion_matrix(rng.normal(size=4))
        assert np.allclose(quaternion_matrix(matrix_quaternion(R)), R, atol=1e-9)
