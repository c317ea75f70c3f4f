"""Ray caster against hand-solved scenes; culling against brute force; rig, drive and movers."""

from __future__ import annotations

import math

import numpy as np

from letsmap.builtins.datasets.synthetic_world.bev import bev_truth
from letsmap.builtins.datasets.synthetic_world.classes import BEV_CAR, BEV_ROAD, CAR, ROAD, SKY
from letsmap.builtins.datasets.synthetic_world.noise import ValueNoise
from letsmap.builtins.datasets.synthetic_world.options import BevOptions, RigOptions
from letsmap.builtins.datasets.synthetic_world.raycast import _intersect, cast_rays, render_view
from letsmap.builtins.datasets.synthetic_world.rig import build_rig
from letsmap.builtins.datasets.synthetic_world.town import (
    BOX,
    CYLINDER,
    GROUND_ROAD,
    Movers,
    PrimitiveList,
    Town,
    generate_town,
)
from letsmap.builtins.datasets.synthetic_world.trajectory import ego_poses
from letsmap.geometry.bev import BevSpec
from tests.synthetic.camera import CAMERA_HEIGHT, FOCAL, HEIGHT, INTRINSICS, WIDTH

# Forward-looking camera at the world origin, CAMERA_HEIGHT up: camera z = world x, camera x = -world y.
CAMERA = np.eye(4)
CAMERA[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
CAMERA[2, 3] = CAMERA_HEIGHT


def _scene(*parts: tuple) -> Town:
    primitives = PrimitiveList()
    for kind, centre, yaw, half in parts:
        primitives.add(kind, centre, yaw, half, 2, (0.5, 0.5, 0.5))
    rng = np.random.default_rng(0)
    frozen = primitives.freeze(rng)
    ground = np.full((400, 400), GROUND_ROAD, dtype=np.uint8)
    return Town(roads=[], ground=ground, origin=(-20.0, -20.0), primitives=frozen, static_count=len(frozen),
                movers=Movers.none(), noise=ValueNoise(rng), sun=np.array([0, 0, 1], dtype=np.float32))


def _depth(town: Town) -> np.ndarray:
    hits = cast_rays(town, town.primitives, np.arange(len(town.primitives)), CAMERA, INTRINSICS, HEIGHT, WIDTH)
    return hits.depth


def test_ground_depth_is_height_times_focal_over_row_offset() -> None:
    depth = _depth(_scene())
    rows = np.arange(HEIGHT) - INTRINSICS[1, 2]
    below = rows > 0
    expected = CAMERA_HEIGHT * FOCAL / rows[below]  # ray (a, b, 1) meets z = 0 at depth h / b
    np.testing.assert_allclose(depth[below], np.broadcast_to(expected[:, None], (below.sum(), WIDTH)), rtol=1e-5)
    assert np.isinf(depth[~below]).all()  # at and above the horizon: sky


def test_box_face_and_rotated_box_edge_depths() -> None:
    centre_pixel = (HEIGHT // 2, WIDTH // 2)  # its ray points straight ahead (a ~ 0, b ~ 0.008)
    depth = _depth(_scene((BOX, (10.0, 0.0, 1.0), 0.0, (1.0, 1.0, 1.0))))
    assert math.isclose(depth[centre_pixel], 9.0, rel_tol=1e-6)  # front face at x = 10 - 1
    # the front face spans |y| <= 1, 0 <= z <= 2 at depth 9: exactly those pixels see it
    a = (np.arange(WIDTH) - INTRINSICS[0, 2]) / FOCAL
    b = (np.arange(HEIGHT) - INTRINSICS[1, 2]) / FOCAL
    on_face = (np.abs(a[None, :] * 9.0) < 0.999) & (CAMERA_HEIGHT - b[:, None] * 9.0 > 0.001) \
        & (CAMERA_HEIGHT - b[:, None] * 9.0 < 1.999)
    np.testing.assert_allclose(depth[on_face], 9.0, rtol=1e-5)
    rotated = _depth(_scene((BOX, (10.0, 0.0, 1.0), math.pi / 4, (1.0, 1.0, 1.0))))
    # world ray (1, -a, -b): it enters the 45-degree box through the face x + y = 10 - sqrt(2)
    a_centre = a[centre_pixel[1]]
    assert math.isclose(rotated[centre_pixel], (10.0 - math.sqrt(2.0)) / (1.0 - a_centre), rel_tol=1e-5)


def test_cylinder_side_depth() -> None:
    depth = _depth(_scene((CYLINDER, (8.0, 0.0, 1.0), 0.0, (0.5, 0.5, 1.0))))
    # world ray (t, -a t): (t - 8)^2 + (a t)^2 = 0.25, the smaller root
    a = (WIDTH // 2 - INTRINSICS[0, 2]) / FOCAL
    qa, qb, qc = 1.0 + a * a, -16.0, 64.0 - 0.25
    t = (-qb - math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)
    assert math.isclose(depth[HEIGHT // 2, WIDTH // 2], t, rel_tol=1e-5)


def test_screen_rectangles_and_occlusion_culling_match_brute_force() -> None:
    rng = np.random.default_rng(1)
    town = generate_town(2, 40.0, False, rng)
    poses = ego_poses(town, 3, 0.5, 1.5, rng)
    rig = build_rig(RigOptions(), HEIGHT, WIDTH)
    candidates = town.primitives_near(poses[1][0, 3], poses[1][1, 3], 60.0)
    for camera in range(4):
        cam_to_world = poses[1] @ rig.cam_to_ego[camera]
        culled = cast_rays(town, town.primitives, candidates, cam_to_world, rig.intrinsics[camera], HEIGHT, WIDTH)
        ground = np.where(culled.primitive == -1, culled.depth, np.inf)  # the analytic plane, untouched
        reference = ground.copy()
        sub = town.primitives.take(candidates)
        with np.errstate(divide="ignore"):
            inv_dz = np.float32(1.0) / culled.directions[2]
        for i in range(len(candidates)):  # every candidate against every ray, no rectangles, no culling
            reference = np.minimum(reference, _intersect(sub, i, culled.origin, *culled.directions, inv_dz))
        np.testing.assert_array_equal(culled.depth, reference)


def test_spatial_index_returns_every_primitive_within_the_radius() -> None:
    town = generate_town(3, 40.0, False, np.random.default_rng(2))
    x, y, radius = 50.0, 30.0, 35.0
    found = set(town.primitives_near(x, y, radius).tolist())
    prims = town.primitives
    distance = np.hypot(prims.center[:, 0] - x, prims.center[:, 1] - y) - prims.footprint_radius()
    assert set(np.nonzero(distance < radius)[0].tolist()) <= found
    assert len(found) < len(prims)  # and it is local


def test_rig_stereo_baseline_and_view_directions() -> None:
    rig = build_rig(RigOptions(baseline=0.6, side_yaw_deg=90, side_pitch_deg=15), HEIGHT, WIDTH)
    left, right = rig.cam_to_ego[0], rig.cam_to_ego[1]
    np.testing.assert_allclose(np.linalg.inv(left) @ right[:, 3], [0.6, 0, 0, 1], atol=1e-12)  # 01 is 0.6 m right
    np.testing.assert_allclose(left[:3, 2], [1, 0, 0], atol=1e-12)  # optical axis = ego forward
    s, c = math.sin(math.radians(15)), math.cos(math.radians(15))
    np.testing.assert_allclose(rig.cam_to_ego[2][:3, 2], [0, c, -s], atol=1e-12)  # image_02 looks left, down
    np.testing.assert_allclose(rig.cam_to_ego[3][:3, 2], [0, -c, -s], atol=1e-12)
    np.testing.assert_allclose(rig.intrinsics[0][:2, 2], [(WIDTH - 1) / 2, (HEIGHT - 1) / 2])


def test_drive_stays_on_the_road_with_bounded_steps_and_turns() -> None:
    rng = np.random.default_rng(4)
    town = generate_town(3, 50.0, False, rng)
    poses = ego_poses(town, 400, 0.5, 1.5, rng)
    steps = np.hypot(*np.diff(poses[:, :2, 3], axis=0).T)
    assert steps.min() >= 0.49 and steps.max() <= 1.51
    heading = np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    assert np.abs(np.diff(heading)).max() < math.radians(12)
    assert np.ptp(heading) > math.radians(60)  # it does turn
    on_road = town.ground_class(poses[:, 0, 3], poses[:, 1, 3]) == GROUND_ROAD
    assert on_road.mean() > 0.97


def test_moving_objects_move_and_static_ones_stay() -> None:
    town = generate_town(2, 40.0, True, np.random.default_rng(5))
    first, later = town.primitives_at(0), town.primitives_at(10)
    statics = slice(0, town.static_count)
    np.testing.assert_array_equal(first.center[statics], later.center[statics])
    moved = np.hypot(*(first.center[town.static_count:, :2] - later.center[town.static_count:, :2]).T)
    assert len(moved) > 0 and (moved > 0.5).mean() > 0.9


def test_rendered_view_has_sky_ground_and_objects() -> None:
    town = generate_town(2, 40.0, False, np.random.default_rng(6))
    rng = np.random.default_rng(7)
    pose = ego_poses(town, 2, 0.5, 1.5, rng)[0]
    rig = build_rig(RigOptions(), HEIGHT, WIDTH)
    view = render_view(town, town.primitives, town.primitives_near(pose[0, 3], pose[1, 3], 100.0),
                       pose @ rig.cam_to_ego[0], rig.intrinsics[0], HEIGHT, WIDTH)
    assert view.rgb.shape == (HEIGHT, WIDTH, 3) and view.rgb.dtype == np.uint8
    assert (view.depth[view.fv_class == SKY] == 0).all()  # sky has no depth
    assert (view.depth[view.fv_class != SKY] > 0).all()
    assert {ROAD, SKY} <= set(np.unique(view.fv_class).tolist())


def test_default_bev_grid_is_skyeyes_and_truth_follows_the_geometry_convention() -> None:
    assert BevOptions().spec() == BevSpec.kitti360_skyeye()
    # one box (a car) 10 m ahead and 2 m to the right of the camera on an all-road ground
    town = _scene((BOX, (10.0, -2.0, 0.75), 0.0, (2.0, 1.0, 0.75)))
    town.primitives.fv_class[:] = CAR
    options = BevOptions(resolution=0.5, rows=40, cols=40)
    bev = bev_truth(town, town.primitives, np.arange(1), CAMERA, options)
    centres = options.spec().cell_centres().numpy()  # [rows, cols, (x, z)]
    x, z = centres[..., 0], centres[..., 1]
    # the car spans world x 8..12 (camera z) and world y -3..-1 (camera x = -y: 1..3)
    expected = np.where((z >= 8) & (z <= 12) & (x >= 1) & (x <= 3), BEV_CAR, BEV_ROAD)
    np.testing.assert_array_equal(bev, expected)
