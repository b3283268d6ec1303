"""``core.fit.field_of_view``: what the colour and depth images cover, and the visibility that the
depth terms read (a body part out of view is not matched to the scan)."""
import numpy as np
import pytest
import torch

from core.data.depth import common_to_color_cam, unproject_pixels_to_common
from core.fit.camera import Camera
from core.fit.field_of_view import in_view


def test_points_outside_the_colour_image_or_behind_the_camera_are_out_of_view():
    cam = Camera.prox_default(np.eye(4))   # world = colour camera frame
    z = 2.0
    bottom = (1080 - cam.cy) / cam.fy * z  # the image's lower edge at 2 m, metres along +y
    pts = np.array([[0.0, 0.0, z],              # image centre
                    [0.0, bottom - 0.01, z],    # just above the lower edge
                    [0.0, bottom + 0.01, z],    # just below it
                    [0.0, 0.0, -z],             # behind the camera
                    [0.0, 0.0, 0.001]])         # at the camera centre
    assert in_view(pts, cam).tolist() == [True, True, False, False, False]


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    from core.data.calibration import load_calibration
    from tests import prox_fixtures as F

    d = tmp_path_factory.mktemp("calib")
    F.write_base(d)
    return load_calibration(d / "calibration")


def _from_depth_pixels(u, v, depth, calibration) -> np.ndarray:
    """(N, 3) colour-camera points seen by the (distorted) IR camera at pixels ``u``, ``v``."""
    common = unproject_pixels_to_common(np.asarray(u, float), np.asarray(v, float), np.full(len(u), depth),
                                        calibration.ir)
    return common_to_color_cam(common, calibration)


def test_the_depth_image_bounds_the_view_where_the_colour_image_is_wider(calibration):
    cam = Camera.from_calibration(calibration, np.eye(4))
    w, h = calibration.ir_intrinsics.width, calibration.ir_intrinsics.height
    rows = [h * 0.3, h * 0.5, h * 0.7]
    inside = _from_depth_pixels([1.0] * 3 + [w - 2.0] * 3, rows * 2, 2.0, calibration)
    outside = _from_depth_pixels([-3.0] * 3 + [w + 2.0] * 3, rows * 2, 2.0, calibration)
    # the colour camera sees all of them (it is wider than the depth camera) ...
    assert in_view(inside, cam).all() and in_view(outside, cam).all()
    # ... the depth camera only those on its pixels, through its lens distortion
    assert in_view(inside, cam, calibration).all()
    assert not in_view(outside, cam, calibration).any()


def _standing_body(model, camera):
    """A standing body in an empty room seen by ``camera``: (frame, scene prep, params, vertices)."""
    from core.fit.scene_prep import prepare_scene
    from core.synth import tiny_scenes as S

    scene = S.simple_scene(table=False)
    prep = prepare_scene(scene, camera=camera, sdf_dim=24, use_cache=False)
    params = S.standing_params(model)
    frame, _ = S.render_frame(model, params, scene, camera, stride=8)
    with torch.no_grad():
        verts = model(**params).vertices[0].numpy()
    return frame, prep, params, verts


def _matched(model, frame, prep, params) -> tuple[dict, dict]:
    """The vertices SMPLify-D's depth stage matches to the scan ({field_of_view: set of
    indices}) and the scan-cleaning report, with and without ``visibility.field_of_view``."""
    from core.fit.config import load_config
    from core.fit.energy import Energy, make_context

    seen, report = {}, {}
    for fov in (True, False):
        cfg = load_config("smplify-d", [f"visibility.field_of_view={str(fov).lower()}"])
        ctx = make_context(frame, prep, model, cfg, [], np.random.default_rng(0))
        e = Energy(ctx, dict(cfg.stages["depth"].weights), params)
        e.refresh()
        seen[fov], report = set(e.vis_idx.tolist()), ctx.scan_report
    return seen, report


def test_the_depth_terms_leave_out_body_parts_below_the_image(anny_model):
    from core.synth import tiny_scenes as S

    cam = S.default_camera(distance=1.2)   # so close that the image ends at the knees
    frame, prep, params, verts = _standing_body(anny_model, cam)
    shown = in_view(verts, cam)
    assert 0.1 < (~shown).mean() < 0.6      # the legs below the image, the rest in it
    seen, _ = _matched(anny_model, frame, prep, params)
    assert all(shown[i] for i in seen[True])             # only vertices in the image are matched
    assert sum(not shown[i] for i in seen[False]) > 50   # without the test, the legs below it were
    assert seen[True] == {i for i in seen[False] if shown[i]}


def test_lost_cells_cover_their_points_and_one_cell_around():
    from core.fit.field_of_view import LostCells

    cam = Camera.prox_default(np.eye(4))
    z = 2.0

    def at(u, v):   # the world point (= colour camera point) at pixel (u, v), 2 m away
        return np.array([[(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z]])

    lost = LostCells.of_points(at(404.0, 204.0), cam, stride=8, grow=1)
    inside = np.concatenate([at(404.0, 204.0), at(412.0, 196.0)])     # its cell, a neighbour
    outside = np.concatenate([at(428.0, 204.0), at(404.0, 180.0), at(1500.0, 900.0)])
    assert in_view(inside, cam).all() and in_view(outside, cam).all()
    assert not in_view(inside, cam, lost=lost).any()
    assert in_view(outside, cam, lost=lost).all()


def test_the_depth_terms_leave_alone_the_legs_whose_scan_the_keypoint_box_dropped(anny_model):
    import dataclasses

    from core.synth import tiny_scenes as S

    frame, prep, params, verts = _standing_body(anny_model, S.default_camera())
    kp = np.asarray(frame.keypoints, np.float64).copy()
    kp[[10, 11, 13, 14, 19, 20, 21, 22, 23, 24], 2] = 0.0     # the knees, ankles and feet undetected
    seen, report = _matched(anny_model, dataclasses.replace(frame, keypoints=kp), prep, params)
    assert report["off_body"] > 100                       # the box dropped the legs' scan points
    low = {i for i in range(len(verts)) if verts[i, 2] < 0.3}   # shins and feet, well below the box
    assert len(low & seen[False]) > 20                    # without the test they were matched
    assert not low & seen[True]                           # with it, they are left alone
    assert seen[True] < seen[False]
