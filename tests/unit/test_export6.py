"""6-DOF cameras in a run's output: the run record, cameras.json, the OpenCV, ROS and bag exports
and the top view.

The recording is the hand-built one of ``test_recording6`` (two tilted wall cameras and a ceiling
camera pitched 80 deg down, one with a wide barrel-distorting lens). Every export is read back
with the reader its users have and checked against the shared model: ``cv2.projectPoints`` with
the exported rvec, tvec, K and D gives ``models.project6``'s pixels of the true robot path, and
every exported transform is ``models.camera6_world_from_optical``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from matplotlib.path import Path as MplPath
from scipy.spatial.transform import Rotation
from test_recording6 import LENSES, POINT_HEIGHT, TRUE_CAMERAS, build_recording

from slacbench.core import models
from slacbench.core.errors import InputError
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import Estimate
from slacbench.eval import bag_export, export
from slacbench.eval.run_files import MOUNT_KEYS, sensors_document, write_run_files
from slacbench.eval.run_record import (
    FORMAT_VERSION,
    FORMAT_VERSION_6DOF,
    RunRecord,
    RunRecordError,
    Scene,
)
from slacbench.eval.topview import (
    FOOTPRINT_SAMPLES_PER_SIDE,
    image_border,
    topview_figure,
    view_footprint,
)

#: Agreement asked of OpenCV's reprojection against the model (px).
PIXEL_TOL = 1e-9
N_CAMERAS = TRUE_CAMERAS.shape[0]


@pytest.fixture(scope="module")
def rec() -> Recording:
    return build_recording(np.random.default_rng(3))


def _random_cov6(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(0.0, 0.03, (n, 6, 6))
    return a @ np.swapaxes(a, 1, 2) + np.diag([1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5])


def _estimate(rec: Recording, rng: np.random.Generator, cameras: np.ndarray | None = None,
              with_cov: bool = True) -> Estimate:
    """The true robot path and cameras (``cameras`` (n, 6), default the truth perturbed),
    with random covariances."""
    t = rec.n_frames
    if cameras is None:
        cameras = TRUE_CAMERAS + rng.normal(0.0, [0.05, 0.05, 0.02, 0.01, 0.01, 0.02],
                                            TRUE_CAMERAS.shape)
    cams = np.broadcast_to(cameras, (t, N_CAMERAS, 6)).copy()
    covs = np.stack([_random_cov6(rng, N_CAMERAS) for _ in range(t)]) if with_cov else None
    return Estimate(timestamps=np.array(rec.timestamps), robot=np.array(rec.ground_truth.robot),
                    update_seconds=np.zeros(t), cameras=cams, cameras_cov=covs)


def _record(rec: Recording, est: Estimate) -> RunRecord:
    return RunRecord(estimator="hand", config={}, seed=0, source=SourceSpec("tiny-2cam"),
                     estimate=est, scene=Scene.of(rec), metrics={"robot_ate_m": 0.0},
                     bound_applies=True, versions={})


def _read_opencv(path: Path) -> cv2.FileStorage:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    return fs


def _world_from_optical(camera6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3) and centre (3,) of the optical frame in the world, from the model."""
    pose = models.camera6_world_from_optical(camera6)
    return pose[:3, :3], pose[:3, 3]


# ----------------------------------------------------------------------------------------------
# OpenCV
# ----------------------------------------------------------------------------------------------


def test_opencv_file_reprojects_the_true_path_like_project6(rec, tmp_path):
    """The true rig exported: cv2.projectPoints of the true robot points with the file's rvec,
    t, K and D is project6's pixel of them."""
    est = _estimate(rec, np.random.default_rng(1), cameras=TRUE_CAMERAS)
    paths = export.write_exports(tmp_path, rec, est, bag=False)
    fs = _read_opencv(paths["opencv"])
    assert fs.getNode("format").string() == "slacbench-opencv-rig-2"
    assert fs.getNode("z_reference").string() == "floor"
    assert fs.getNode("point_height_m").real() == POINT_HEIGHT
    truth = rec.ground_truth.robot
    model_px, _, in_view = models.project6(truth, TRUE_CAMERAS, LENSES, POINT_HEIGHT)
    world = np.column_stack([truth[:, :2], np.full(len(truth), POINT_HEIGHT)])
    worst, seen = 0.0, 0
    for k in range(N_CAMERAS):
        node = fs.getNode(f"camera{k}")
        K, D, R, t, rvec = (node.getNode(key).mat() for key in ("K", "D", "R", "t", "rvec"))
        assert np.array_equal(K, LENSES[k].matrix())
        assert np.array_equal(D, LENSES[k].distortion().reshape(1, 5))
        want_rotation, want_center = _world_from_optical(TRUE_CAMERAS[k])
        assert np.allclose(R, want_rotation.T, atol=1e-15)
        assert np.allclose(-R.T @ t.ravel(), want_center, atol=1e-12)
        assert np.max(np.abs(cv2.Rodrigues(rvec)[0] - R)) < 1e-15
        assert np.allclose(node.getNode("pose_6dof").mat().ravel(), TRUE_CAMERAS[k], atol=1e-15)
        assert np.allclose(node.getNode("pose_6dof_cov").mat(), est.cameras_cov[-1, k], atol=1e-15)
        assert math.isclose(node.getNode("height_above_point_m").real(),
                            TRUE_CAMERAS[k, 2] - POINT_HEIGHT, abs_tol=1e-15)
        size = node.getNode("image_size")
        assert (size.at(0).real(), size.at(1).real()) == (LENSES[k].width, LENSES[k].height)
        seen_k = in_view[:, k]
        cv_px, _ = cv2.projectPoints(world[seen_k], rvec, t, K, D)
        worst = max(worst, float(np.max(np.abs(cv_px[:, 0] - model_px[seen_k, k]))))
        seen += int(seen_k.sum())
    assert seen > 50 and worst < PIXEL_TOL, (seen, worst)


def test_opencv_reprojects_floor_points_over_the_whole_image_of_random_cameras(rec):
    """Random poses (any yaw, roll, pitch up to +-89 deg): points the model sees anywhere in the
    image, through backproject6, come back through cv2.projectPoints to their pixel."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for trial in range(40):
        lens = LENSES[trial % N_CAMERAS]
        pose = np.array([*rng.uniform(-5, 5, 2), rng.uniform(1.0, 4.0),
                         rng.uniform(-0.5, 0.5), rng.uniform(0.2, math.radians(89.0)),
                         rng.uniform(-math.pi, math.pi)])
        cams = np.broadcast_to(TRUE_CAMERAS, (rec.n_frames, N_CAMERAS, 6)).copy()
        cams[-1, trial % N_CAMERAS] = pose
        est = replace(_estimate(rec, rng, with_cov=False), cameras=cams)
        cam = export.rig_export(rec, est).cameras[trial % N_CAMERAS]
        pixels = rng.uniform([0, 0], [lens.width, lens.height], (200, 2))
        points, _ = models.backproject6(pixels[:, None], pose[None], lens, POINT_HEIGHT)
        hit = np.all(np.isfinite(points[:, 0]), axis=1)
        world = np.column_stack([points[hit, 0], np.full(int(hit.sum()), POINT_HEIGHT)])
        model_px, _, _ = models.project6(np.column_stack([points[hit, 0], np.zeros(hit.sum())]),
                                         pose, lens, POINT_HEIGHT)
        cv_px, _ = cv2.projectPoints(world, cam.rotation_vector, cam.translation, lens.matrix(),
                                     lens.distortion())
        worst = max(worst, float(np.max(np.abs(cv_px[:, 0] - model_px[:, 0]))))
    assert worst < PIXEL_TOL, worst


def test_the_rvec_stays_exact_where_cv2_rodrigues_loses_digits():
    """A world-to-optical rotation by nearly pi: the file's rvec (from the quaternion) is exact,
    OpenCV's matrix-to-vector conversion is not."""
    axis = np.array([0.3, -0.8, 0.52]) / np.linalg.norm([0.3, -0.8, 0.52])
    r_optical_world = models.so3_exp((math.pi - 2e-5) * axis)
    body = (models.OPTICAL_FROM_BODY.T @ r_optical_world).T  # world from body
    pose = np.array([1.0, 2.0, 2.5, *models.euler_from_rotation(body)])
    cam = export.CameraExport(
        name="camera0", intrinsics=LENSES[0], pose=pose, pose_cov=None, drop=2.0,
        center=pose[:3], rotation=models.camera6_world_from_optical(pose)[:3, :3].T,
        translation=np.zeros(3))
    assert np.allclose(cam.rotation, r_optical_world, atol=1e-15)
    assert np.max(np.abs(cv2.Rodrigues(cam.rotation_vector)[0] - cam.rotation)) < 1e-15
    assert np.max(np.abs(cv2.Rodrigues(cv2.Rodrigues(cam.rotation)[0])[0] - cam.rotation)) > 1e-13


# ----------------------------------------------------------------------------------------------
# ROS 2 transforms, URDF, covariance
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("with_link", [True, False])
def test_tf_and_urdf_are_camera6_world_from_optical(rec, tmp_path, with_link):
    rng = np.random.default_rng(2)
    est = _estimate(rec, rng)
    final = est.cameras[-1]
    paths = export.write_exports(tmp_path, rec, est, with_link=with_link, parent_frame="map",
                                 bag=False)
    doc = yaml.safe_load(paths["tf"].read_text())
    assert doc["format"] == "slacbench-ros-tf-2" and doc["fixed_by_model"] == []
    assert doc["z_reference"] == "floor" and doc["point_height_m"] == POINT_HEIGHT
    by_child = {tf["child"]: tf for tf in doc["transforms"]}
    robot = ET.parse(paths["urdf"]).getroot()
    joints = {j.find("child").get("link"): j for j in robot.findall("joint")}

    def urdf_pose(frame: str) -> tuple[Rotation, np.ndarray]:
        joint = joints.get(frame)
        if joint is None:
            return Rotation.identity(), np.zeros(3)
        origin = joint.find("origin")
        r_parent, p_parent = urdf_pose(joint.find("parent").get("link"))
        xyz = np.array([float(v) for v in origin.get("xyz").split()])
        rpy = [float(v) for v in origin.get("rpy").split()]
        return r_parent * Rotation.from_euler("xyz", rpy), p_parent + r_parent.apply(xyz)

    for k, cam in enumerate(doc["cameras"]):
        want_rotation, want_center = _world_from_optical(final[k])
        if with_link:
            link, optical = by_child[f"camera{k}_link"], by_child[f"camera{k}_optical"]
            assert link["parent"] == "map" and optical["parent"] == f"camera{k}_link"
            r_link = Rotation.from_quat(link["rotation_xyzw"])
            # The REP-103 link is the camera's body frame: its rpy is the pose's.
            assert np.allclose(r_link.as_matrix(), models.camera6_rotations(final[k]), atol=1e-15)
            assert np.allclose(link["rpy"], models.wrap_angle(final[k, 3:6]), atol=1e-15)
            rotation = (r_link * Rotation.from_quat(optical["rotation_xyzw"])).as_matrix()
            center = np.array(link["translation"]) + r_link.apply(optical["translation"])
        else:
            tf = by_child[f"camera{k}_optical"]
            assert tf["parent"] == "map" and cam["link_frame"] is None
            rotation = Rotation.from_quat(tf["rotation_xyzw"]).as_matrix()
            assert np.allclose(Rotation.from_euler("xyz", tf["rpy"]).as_matrix(), want_rotation,
                               atol=1e-15)
            center = np.array(tf["translation"])
        assert np.allclose(rotation, want_rotation, atol=1e-15)
        assert np.allclose(center, want_center, atol=1e-12)
        direct = Rotation.from_quat(cam["optical_rotation_xyzw"]).as_matrix()
        assert np.allclose(direct, want_rotation, atol=1e-15)
        assert np.allclose(cam["optical_translation"], want_center, atol=1e-12)
        assert np.allclose(cam["pose_6dof"][:3], final[k, :3], atol=1e-15)
        assert np.allclose(np.array(cam["covariance_6dof"]), est.cameras_cov[-1, k], atol=1e-15)
        r_urdf, p_urdf = urdf_pose(f"camera{k}_optical")
        assert np.allclose(r_urdf.as_matrix(), want_rotation, atol=1e-15)
        assert np.allclose(p_urdf, want_center, atol=1e-12)


def _ros_step(camera6: np.ndarray, step: np.ndarray) -> np.ndarray:
    """ROS ``[dp, dtheta]`` of moving the parameters by ``step``: the centre's move and the
    rotation ``R' R^T`` as a rotation vector about the parent's axes."""
    moved = camera6 + step
    turn = models.so3_log(models.camera6_rotations(moved) @ models.camera6_rotations(camera6).T)
    return np.concatenate([moved[:3] - camera6[:3], turn])


def test_ros_covariance_is_the_parameter_covariance_through_the_pose_perturbation():
    """The map of parameter steps to ROS's [dp, dtheta about the parent's axes], by central
    differences of the rotation itself, carries the covariance as pose_covariance_ros does."""
    rng = np.random.default_rng(4)
    eps = 1e-6
    for camera in (*TRUE_CAMERAS, np.array([0.0, 0.0, 2.0, 0.0, math.radians(89.9), 1.0])):
        jac = np.column_stack([(_ros_step(camera, eps * e) - _ros_step(camera, -eps * e))
                               / (2 * eps) for e in np.eye(6)])
        cov = _random_cov6(rng, 1)[0]
        got = export.pose_covariance_ros(camera, cov)
        want = jac @ cov @ jac.T
        assert np.array_equal(got, got.T)
        assert np.max(np.abs(got - want)) < 1e-8 * np.max(np.abs(want))


def test_a_level_camera_gives_the_planar_ros_covariance():
    """Zero roll and pitch, covariance on x, y, yaw only: the planar export's 6x6."""
    planar = _random_cov6(np.random.default_rng(5), 1)[0][np.ix_([0, 1, 5], [0, 1, 5])]
    cov6 = np.zeros((6, 6))
    cov6[np.ix_([0, 1, 5], [0, 1, 5])] = planar
    got = export.pose_covariance_ros(np.array([1.0, -2.0, 2.4, 0.0, 0.0, 2.2]), cov6)
    assert np.allclose(got, export.pose_covariance_6d(planar), atol=1e-17)


def test_tf_yaml_covariance_is_pose_covariance_ros(rec, tmp_path):
    rng = np.random.default_rng(6)
    est = _estimate(rec, rng)
    doc = yaml.safe_load(export.write_exports(tmp_path, rec, est, bag=False)["tf"].read_text())
    rig = export.rig_export(rec, est)
    for k, cam in enumerate(doc["cameras"]):
        want = export.pose_covariance_ros(rig.cameras[k].pose, est.cameras_cov[-1, k])
        assert np.array_equal(np.array(cam["covariance"]), want)
        assert np.all(np.linalg.eigvalsh(want) > 0)
    none = yaml.safe_load(export.write_exports(tmp_path / "b", rec,
                                               _estimate(rec, rng, with_cov=False),
                                               bag=False)["tf"].read_text())
    assert all(c["covariance"] is None and c["covariance_6dof"] is None for c in none["cameras"])


# ----------------------------------------------------------------------------------------------
# The bag
# ----------------------------------------------------------------------------------------------


def test_bag_static_transforms_carry_the_full_pose(rec, tmp_path):
    from rosbags.rosbag2 import Reader

    est = _estimate(rec, np.random.default_rng(8))
    path = bag_export.write_estimate_bag(tmp_path / "bag", rec, est, with_link=False)
    store = bag_export._typestore()
    with Reader(path) as reader:
        statics = [store.deserialize_cdr(raw, conn.msgtype)
                   for conn, _, raw in reader.messages()
                   if conn.topic == bag_export.TF_STATIC_TOPIC]
    assert len(statics) == 1 and len(statics[0].transforms) == N_CAMERAS
    for k, tf in enumerate(statics[0].transforms):
        want_rotation, want_center = _world_from_optical(est.cameras[-1, k])
        q, p = tf.transform.rotation, tf.transform.translation
        assert tf.child_frame_id == f"camera{k}_optical"
        assert np.allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), want_rotation,
                           atol=1e-15)
        assert np.allclose([p.x, p.y, p.z], want_center, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------


def _with_nan(a: np.ndarray, index: tuple[int, ...]) -> np.ndarray:
    out = np.array(a)
    out[index] = np.nan
    return out


@pytest.mark.parametrize("change, field", [
    (lambda e: replace(e, cameras=e.cameras[..., :3], cameras_cov=None),
     "estimate.cameras must have shape Tx3x6"),
    (lambda e: replace(e, cameras_cov=e.cameras_cov[..., :3, :3]),
     "estimate.cameras_cov must have shape"),
    (lambda e: replace(e, cameras=_with_nan(e.cameras, (-1, 1, 4))), "estimate.cameras: camera 1"),
    (lambda e: replace(e, cameras_cov=e.cameras_cov + np.triu(np.full((6, 6), 0.01), 1)),
     "not symmetric"),
])
def test_bad_6dof_estimates_are_input_errors_naming_the_field(rec, tmp_path, change, field):
    bad = change(_estimate(rec, np.random.default_rng(9)))
    with pytest.raises(InputError, match=field):
        export.write_exports(tmp_path / "run", rec, bad)
    assert not (tmp_path / "run").exists(), "nothing is written when the input is bad"


def test_a_point_height_other_than_the_recordings_is_refused(rec, tmp_path):
    est = _estimate(rec, np.random.default_rng(10))
    with pytest.raises(InputError, match="point_height 0.5 m differs"):
        export.write_exports(tmp_path, rec, est, point_height=0.5)
    same = export.write_exports(tmp_path, rec, est, point_height=POINT_HEIGHT, bag=False)
    assert same["opencv"].exists()


# ----------------------------------------------------------------------------------------------
# Run record and cameras.json
# ----------------------------------------------------------------------------------------------


def test_a_6dof_run_record_round_trips_as_version_2(rec, tmp_path):
    record = _record(rec, _estimate(rec, np.random.default_rng(11)))
    assert record.scene.camera_dim == 6 and record.scene.lenses == LENSES
    assert record.scene.point_height == POINT_HEIGHT and record.scene.camera_heights.shape == (0,)
    back = RunRecord.load(record.save(tmp_path / "run"))
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    assert doc["format_version"] == FORMAT_VERSION_6DOF and doc["camera_dof"] == 6
    assert back.scene.lenses == LENSES and back.scene.point_height == POINT_HEIGHT
    for f in dataclasses.fields(record.scene):
        a, b = getattr(record.scene, f.name), getattr(back.scene, f.name)
        assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), f.name
    assert np.array_equal(back.estimate.cameras_cov, record.estimate.cameras_cov)


@pytest.mark.parametrize("edit, message", [
    (lambda d: {**d, "format_version": 3}, "reads versions 1 .planar cameras. and 2"),
    (lambda d: {k: v for k, v in d.items() if k != "camera_dof"}, "camera_dof"),
    (lambda d: {**d, "format_version": FORMAT_VERSION}, "camera_dof 6"),
    (lambda d: {**d, "lenses": d["lenses"][:2]}, "2 lenses for 3"),
    (lambda d: {**d, "lenses": [{**d["lenses"][0], "fx": -1.0}, *d["lenses"][1:]]}, "fx"),
    (lambda d: {**d, "point_height_m": None}, "point_height"),
])
def test_a_6dof_record_with_a_wrong_version_or_scene_is_refused(rec, tmp_path, edit, message):
    out = _record(rec, _estimate(rec, np.random.default_rng(12))).save(tmp_path / "run")
    doc = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps(edit(doc)))
    with pytest.raises(RunRecordError, match=message):
        RunRecord.load(out)


def test_cameras_json_carries_the_6dof_pose_covariance_lens_and_truth(rec, tmp_path):
    est = _estimate(rec, np.random.default_rng(13))
    out = write_run_files(_record(rec, est), tmp_path / "run", plot=True, recording=rec)
    doc = json.loads((out / "cameras.json").read_text())
    assert doc == sensors_document(_record(rec, est))
    assert doc["camera_model"] == "6dof" and doc["point_height_m"] == POINT_HEIGHT
    assert "roll, pitch, yaw in rad" in doc["units"]
    for k, cam in enumerate(doc["cameras"]):
        assert cam["estimate"] == est.cameras[-1, k].tolist()
        assert cam["estimate_cov"] == est.cameras_cov[-1, k].tolist()
        assert cam["truth"] == TRUE_CAMERAS[k].tolist()
        assert cam["prior"] == rec.prior.camera_mean[k].tolist()
        assert cam["lens"] == dataclasses.asdict(LENSES[k])
        mount = cam["estimate_mount"]
        assert list(mount) == list(MOUNT_KEYS)
        assert np.allclose([mount[key] for key in MOUNT_KEYS],
                           [*est.cameras[-1, k, :3], *np.degrees(est.cameras[-1, k, 3:])],
                           rtol=0, atol=1e-12)
        assert "height_m" not in cam
    for name in (*export.FILE_NAMES.values(), "run.png", "run.json", "metrics.json"):
        assert (out / name).exists(), name


# ----------------------------------------------------------------------------------------------
# The top view
# ----------------------------------------------------------------------------------------------


def test_the_footprint_is_what_the_image_border_sees():
    """Footprint points inside reach project back to the border pixels they came from; the
    others lie at reach."""
    reach = 6.0
    for k in range(N_CAMERAS):
        camera, lens = TRUE_CAMERAS[k], LENSES[k]
        outline = view_footprint(camera, lens, POINT_HEIGHT, reach)
        border = image_border(lens)
        assert outline.shape == border.shape and np.all(np.isfinite(outline))
        distance = np.linalg.norm(outline - camera[:2], axis=1)
        inside = distance < reach - 1e-9
        assert np.all(distance <= reach + 1e-9) and inside.any()
        px, _, _ = models.project6(np.column_stack([outline[inside], np.zeros(inside.sum())]),
                                   camera, lens, POINT_HEIGHT)
        assert np.max(np.abs(px[:, 0] - border[inside])) < 1e-6
    # The ceiling camera (80 deg down) sees the point below it; the wall camera (25 deg) does not.
    below = [tuple(TRUE_CAMERAS[k, :2]) for k in range(N_CAMERAS)]
    for k, sees_below in ((0, False), (2, True)):
        outline = MplPath(view_footprint(TRUE_CAMERAS[k], LENSES[k], POINT_HEIGHT, reach))
        assert outline.contains_point(below[k]) == sees_below


@pytest.mark.parametrize("room", [None, (6.0, 5.0)])
def test_the_top_view_draws_6dof_cameras(rec, room):
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    record = _record(rec, _estimate(rec, np.random.default_rng(14)))
    scene = replace(record.scene, room=room)
    fig = topview_figure(scene, {"hand": record.estimate})
    ax = fig.axes[0]
    # One footprint per estimated and per true camera, cut at the walls when there is a room.
    outlines = [a for a in ax.get_children() if isinstance(a, Line2D)
                and len(a.get_xdata()) == 4 * FOOTPRINT_SAMPLES_PER_SIDE + 1]
    assert len(outlines) == 2 * N_CAMERAS
    if room is not None:  # cut at the walls, and what lies beyond does not widen the figure
        for a in outlines:
            clip = ax.transData.inverted().transform_bbox(a.get_clip_box())
            assert np.allclose(clip.bounds, (0.0, 0.0, *room), atol=1e-9)
        assert ax.get_xlim()[1] < room[0] + 1.0 and ax.get_ylim()[1] < room[1] + 1.0
    plt.close(fig)


def test_a_planar_record_keeps_format_version_1(tmp_path):
    from synthetic_runs import synthetic_record

    record = synthetic_record(np.random.default_rng(0))
    assert record.scene.camera_dim == 3 and record.scene.lenses == ()
    record.save(tmp_path / "run")
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    assert doc["format_version"] == FORMAT_VERSION
    assert not {"camera_dof", "lenses", "point_height_m"} & set(doc)
    assert "camera_model" not in sensors_document(record)


@pytest.mark.parametrize("room", [(8.0, 6.0), (8.5, 6.2), (10.0, 6.5), (6.0, 6.0)])
def test_the_top_view_stays_inside_its_figure(room):
    """Axes labels and the legend beside the room stay on the figure for any room's aspect."""
    import matplotlib.pyplot as plt
    from synthetic_runs import synthetic_record

    record = synthetic_record(np.random.default_rng(1))
    fig = topview_figure(replace(record.scene, room=room), {"filter": record.estimate})
    fig.canvas.draw()
    box = fig.axes[0].get_tightbbox(fig.canvas.get_renderer())
    assert box.x0 >= 0.0 and box.x1 <= fig.bbox.x1 and box.y0 >= 0.0 and box.y1 <= fig.bbox.y1
    plt.close(fig)


@pytest.mark.parametrize("scenario", ["ceiling-4cam", "mixed-6cam"])
def test_the_true_rig_of_a_6dof_scenario_reprojects_its_robot_path(tmp_path, scenario):
    """End to end on the built-ins: the simulated truth exported, the true path reprojected by
    OpenCV through the exported rvec, t, K and distortion onto project6's pixels."""
    from slacbench.datasets.scenario import load_scenario
    from slacbench.datasets.simulator import simulate

    sim = simulate(load_scenario(scenario), 0)
    t, n = sim.n_frames, sim.n_cameras
    truth = sim.ground_truth
    est = Estimate(timestamps=np.array(sim.timestamps), robot=np.array(truth.robot),
                   update_seconds=np.zeros(t),
                   cameras=np.broadcast_to(truth.cameras, (t, n, 6)).copy())
    fs = _read_opencv(export.write_exports(tmp_path, sim, est, bag=False)["opencv"])
    height = sim.cameras.point_height
    model_px, _, in_view = models.project6(truth.robot, truth.cameras, sim.cameras.lenses, height)
    world = np.column_stack([truth.robot[:, :2], np.full(t, height)])
    for k in range(n):
        node = fs.getNode(f"camera{k}")
        K, D, t_vec, rvec = (node.getNode(key).mat() for key in ("K", "D", "t", "rvec"))
        assert np.any(D != 0.0)  # the built-ins' lenses distort
        assert in_view[:, k].sum() > 0.2 * t
        cv_px, _ = cv2.projectPoints(world[in_view[:, k]], rvec, t_vec, K, D)
        assert np.max(np.abs(cv_px[:, 0] - model_px[in_view[:, k], k])) < PIXEL_TOL
