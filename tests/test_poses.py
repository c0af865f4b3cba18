"""Where the map decides its poses: each pose source and its gate, the prior chain, and ICP (robust,
refusing geometry that cannot fix the motion), on synthetic geometry with exact answers."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.build import resolve_pose_source
from hawkstereo.mapping.frames import _chain_prior
from hawkstereo.mapping.poses import POSE_SOURCES, _translation_icp, refine_icp, unconstrained
from hawkstereo.transforms import invert, make_pose, transform_points
from test_map import plane_sequence

VOXEL = 0.05


class _Seq:
    """What resolve_pose_source reads of a sequence: 3 frames over 0.2 s, truth and a 200 Hz IMU when asked."""

    def __init__(self, truth: bool, imu: bool):
        from hawkstereo.sequences.base import ImuSamples

        self.root = "seq"
        self.times_ns = np.array([0, 100_000_000, 200_000_000])
        self.truth_poses = np.zeros((3, 4, 4)) if truth else None
        t = np.arange(0, 300_000_000, 5_000_000)
        self.imu = ImuSamples(t, np.zeros((len(t), 3)), np.zeros((len(t), 3))) if imu else None
        self.imu_refused = None  # the reader kept the IMU

    def imu_frame_times(self):
        return self.times_ns  # no declared camera-IMU offset


@pytest.mark.parametrize(
    "truth, imu, requested, expected",
    [
        (True, True, "auto", "gt"),
        (False, True, "auto", "vio"),  # the cameras' own odometry where there is no truth, with the IMU
        (False, False, "auto", "vo"),
        (True, False, "icp", "gt+icp"),  # ICP refines the best prior there is
        (False, True, "icp", "imu+icp"),
        (False, False, "icp", "icp"),
        (True, True, "gt+icp", "gt+icp"),
        (True, True, "imu", "imu"),
    ],
)
def test_each_pose_source_resolves(truth, imu, requested, expected):
    assert resolve_pose_source(_Seq(truth, imu), requested) == expected
    assert expected in POSE_SOURCES


@pytest.mark.parametrize(
    "truth, imu, requested, needle",
    [
        (False, True, "gt", "needs poses"),
        (False, True, "gt+icp", "needs poses"),
        (True, False, "imu", "needs IMU samples"),
        (True, False, "imu+icp", "needs IMU samples"),
        (True, True, "slam", "is unknown"),
    ],
)
def test_a_pose_source_the_sequence_cannot_give_is_refused(truth, imu, requested, needle):
    with pytest.raises(HawkStereoError, match=needle):
        resolve_pose_source(_Seq(truth, imu), requested)


def test_chain_prior_carries_the_source_motion_onto_the_refined_pose():
    rng = np.random.default_rng(0)
    poses = [make_pose(Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix(), rng.normal(0, 1, 3)) for _ in range(3)]
    prior = np.array(poses)
    used = np.full((3, 4, 4), np.nan)
    np.testing.assert_allclose(_chain_prior(0, used, prior, None, None), prior[0])  # the first frame: the prior
    np.testing.assert_allclose(_chain_prior(0, used, None, None, None), np.eye(4))  # no source: the origin
    used[1] = make_pose(np.eye(3), [0.3, 0, 0]) @ prior[1]  # ICP moved frame 1 by 0.3 m in the world
    chained = _chain_prior(2, used, prior, 1, None)
    # frame 2 keeps the source's motion from frame 1 to 2, applied to frame 1's refined pose
    np.testing.assert_allclose(invert(used[1]) @ chained, invert(prior[1]) @ prior[2], atol=1e-12)


def test_chain_prior_without_a_source_extrapolates_constant_velocity():
    used = np.full((3, 4, 4), np.nan)
    used[0], used[1] = (
        make_pose(np.eye(3), [0, 0, 0]),
        make_pose(Rotation.from_euler("z", 5, degrees=True).as_matrix(), [0.2, 0, 0]),
    )
    predicted = _chain_prior(2, used, None, 1, 0)
    np.testing.assert_allclose(predicted, used[1] @ used[1], atol=1e-12)  # the same step once more
    np.testing.assert_allclose(_chain_prior(1, used, None, 0, None), used[0])  # one pose: stand still


def _cloud(xyz):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=6 * VOXEL, max_nn=30))
    return pcd


def _room(n=6000, seed=0):
    """A floor, two walls and three posts, in the camera's frame 2-4 m ahead: every direction constrained."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.5, 1.5, (n, 2))
    floor = np.c_[u[:, 0], np.full(n, 1.0), 3 + u[:, 1]]
    back = np.c_[u[:, 0], u[:, 1] / 1.5 - 0.5, np.full(n, 4.5)]
    side = np.c_[np.full(n, -1.5), u[:, 1] / 1.5 - 0.5, 3 + u[:, 0]]
    posts = []
    for x, z in ((-0.5, 2.5), (0.6, 3.2), (0.0, 3.8)):
        a, h = rng.uniform(0, 2 * np.pi, n // 3), rng.uniform(-1, 1, n // 3)
        posts.append(np.c_[x + 0.12 * np.cos(a), h, z + 0.12 * np.sin(a)])
    return np.vstack([floor, back, side, *posts])


def _plane(n=8000, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.5, 1.5, (n, 2))
    return np.c_[u, np.full(n, 4.0)]


def _error(pose, truth):
    delta = invert(truth) @ pose
    return np.linalg.norm(delta[:3, 3]), np.degrees(Rotation.from_matrix(delta[:3, :3]).magnitude())


def test_six_dof_icp_recovers_a_known_offset():
    scene = _room()
    truth = make_pose(Rotation.from_euler("xyz", [1.0, -2.0, 1.5], degrees=True).as_matrix(), [0.06, -0.03, 0.05])
    target = _cloud(transform_points(truth, scene))
    result = refine_icp(scene, target, np.eye(4), voxel_m=VOXEL)
    moved, turned = _error(result.pose, truth)
    assert result.accepted and result.fitness > 0.9
    assert moved < 0.01 and turned < 0.2


def test_six_dof_icp_refuses_a_lone_plane_instead_of_sliding_along_it():
    plane = _plane()
    truth = make_pose(np.eye(3), [0.2, 0.0, 0.0])  # the rig slid 20 cm along the plane
    target = _cloud(transform_points(truth, plane))
    result = refine_icp(plane, target, np.eye(4), voxel_m=VOXEL)
    assert not result.accepted and "constrains the translation poorly" in result.reason
    np.testing.assert_array_equal(result.pose, np.eye(4))  # the prior is kept, and the reason said
    assert "translation" in unconstrained(_cloud(plane), target, truth, 4 * VOXEL)
    assert unconstrained(_cloud(_room()), _cloud(_room()), np.eye(4), 4 * VOXEL) == ""


def test_the_robust_kernel_keeps_a_clutter_cluster_from_pulling_the_pose():
    """A third of the frame is clutter 8-15 cm in front of the map's back wall (within the correspondence
    distance): least squares is pulled towards it, Tukey's kernel is not."""
    import open3d as o3d

    rng = np.random.default_rng(3)
    scene = _room()
    clutter = np.c_[rng.uniform(-1, 1, 4000), rng.uniform(-1, 0.5, 4000), 4.5 - rng.uniform(0.08, 0.15, 4000)]
    target = _cloud(scene)
    frame = np.vstack([scene, clutter])
    robust = refine_icp(frame, target, np.eye(4), voxel_m=VOXEL)
    reg = o3d.pipelines.registration
    src = _cloud(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(frame)).voxel_down_sample(2 * VOXEL).points)
    plain = reg.registration_icp(src, target, 4 * VOXEL, np.eye(4), reg.TransformationEstimationPointToPlane())
    assert _error(robust.pose, np.eye(4))[0] < 0.5 * _error(plain.transformation, np.eye(4))[0]
    assert _error(robust.pose, np.eye(4))[0] < 0.01


def test_translation_icp_solves_the_translation_and_refuses_a_plane():
    scene = _room()
    truth = make_pose(np.eye(3), [0.04, 0.02, -0.05])
    target = _cloud(transform_points(truth, scene))
    pose = _translation_icp(_cloud(scene), target, np.eye(4), 4 * VOXEL)
    np.testing.assert_allclose(pose[:3, 3], truth[:3, 3], atol=0.005)
    np.testing.assert_array_equal(pose[:3, :3], np.eye(3))  # the attitude is the prior's, untouched
    plane = _plane()
    assert _translation_icp(_cloud(plane), _cloud(plane + [0.1, 0, 0]), np.eye(4), 4 * VOXEL) is None


def test_poses_icp_on_a_plane_reports_the_frames_it_cannot_place(tmp_path, capsys):
    """The tests' own plane sequence with no poses: 6-DoF ICP used to accept every frame (fitness 1.0) and
    keep the camera at x = 0 while it slid 0.72 m; now each such frame is reported, not fused."""
    plane_sequence(tmp_path / "seq", poses=False)
    out = tmp_path / "map"
    assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--poses", "icp", "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    skipped = summary["frames_skipped"]
    assert [s["frame"] for s in skipped] == [1, 2, 3] and summary["frames_used"] == 1
    assert all("ICP refused" in s["reason"] and "constrains" in s["reason"] for s in skipped)
    assert "skipped frame 1" in capsys.readouterr().err


def test_points_beyond_the_maps_extent_are_refused():
    from hawkstereo.mapping.fusion import voxel_keys

    assert len(voxel_keys(np.array([[1.0, 2.0, 3.0], [-4.0, 0.0, 9.0]]), VOXEL)) == 2
    with pytest.raises(HawkStereoError, match="beyond the map's extent"):
        voxel_keys(np.array([[1e9, 0.0, 0.0]]), VOXEL)  # a pose in millimetres read as metres
