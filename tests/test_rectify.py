import json

import cv2
import numpy as np
import pytest

from conftest import shared
from hawkstereo.calib_formats import load_raw_calibration
from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.rectify import (
    RawStereoCalibration,
    load_kalibr_pair,
    load_opencv_stereo_yaml,
    make_rectifier,
    rectify_pair,
)

SIZE = (752, 480)


def synthetic_raw(**overrides) -> RawStereoCalibration:
    """An EuRoC-like rig: strong radtan distortion, a 1 degree rotation, 0.1 m baseline."""
    fields = dict(
        K_left=np.array([[458.0, 0, 367.0], [0, 457.0, 248.0], [0, 0, 1]]),
        dist_left=np.array([-0.28, 0.074, 2e-4, 2e-5]),
        K_right=np.array([[457.0, 0, 380.0], [0, 456.0, 255.0], [0, 0, 1]]),
        dist_right=np.array([-0.284, 0.075, -1e-4, -3e-5, 0.0]),
        R=cv2.Rodrigues(np.deg2rad(1.0) * np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3]))[0],
        T=np.array([-0.1, 0.002, 0.001]),
        size=SIZE,
    )
    fields.update(overrides)
    return RawStereoCalibration(**fields)


def test_synthetic_points_share_rows_and_triangulate_exactly():
    raw = synthetic_raw()
    rect = make_rectifier(raw)
    assert rect.calib.size == SIZE and rect.calib.doffs == 0.0
    assert rect.calib.baseline_m == pytest.approx(np.linalg.norm(raw.T), rel=1e-9)
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-1, 1, 400), rng.uniform(-0.6, 0.6, 400), rng.uniform(2, 8, 400)])
    left_px = cv2.projectPoints(points, np.zeros(3), np.zeros(3), raw.K_left, raw.dist_left)[0].reshape(-1, 2)
    right_px = cv2.projectPoints(points, cv2.Rodrigues(raw.R)[0], raw.T, raw.K_right, raw.dist_right)[0].reshape(-1, 2)
    # keep points well inside both views (radtan is not invertible far outside the image)
    inside = np.all(
        (left_px > 20) & (left_px < np.array(SIZE) - 20) & (right_px > 20) & (right_px < np.array(SIZE) - 20), axis=1
    )
    points, left_px, right_px = points[inside], left_px[inside], right_px[inside]
    assert len(points) > 150
    left_r, right_r = rect.rectify_points(left_px), rect.rectify_points(right_px, right=True)
    assert np.abs(left_r[:, 1] - right_r[:, 1]).max() < 0.01
    # triangulation with the rectified calibration gives the points in the rectified-left frame
    expected = points @ rect.R_left.T
    found = rect.calib.triangulate(left_r, right_r)
    np.testing.assert_allclose(found[:, 2], expected[:, 2], rtol=1e-5)
    np.testing.assert_allclose(found, expected, atol=1e-4)
    # the remap tables (what rectify_pair uses) send each rectified pixel back to its source pixel
    for (map_x, map_y), rect_px, raw_px in ((rect.maps[:2], left_r, left_px), (rect.maps[2:], right_r, right_px)):
        grid = rect_px.astype(np.float32).reshape(-1, 1, 2)
        src = np.column_stack([cv2.remap(m, grid, None, cv2.INTER_LINEAR).ravel() for m in (map_x, map_y)])
        assert np.median(np.abs(src - raw_px)) < 0.02 and np.abs(src - raw_px).max() < 0.1


def test_rectify_pair_sizes_and_bad_values():
    rect = make_rectifier(synthetic_raw())
    image = np.full(SIZE[::-1], 128, np.uint8)
    left, right = rectify_pair(rect, image, image)
    assert left.dtype == np.uint8 and left.shape == right.shape == SIZE[::-1]
    # alpha = 0 keeps valid pixels only: no black border in the middle rows
    assert left[SIZE[1] // 2].min() > 0
    with pytest.raises(HawkStereoError, match="right image is 100x50 .* 752x480"):
        rectify_pair(rect, image, np.zeros((50, 100), np.uint8))
    with pytest.raises(HawkStereoError, match="'T' is zero"):
        synthetic_raw(T=np.zeros(3))
    with pytest.raises(HawkStereoError, match="'K_left' needs positive focal"):
        synthetic_raw(K_left=np.diag([-1.0, 1.0, 1.0]))
    with pytest.raises(HawkStereoError, match="'R' is not a rotation"):
        synthetic_raw(R=np.eye(3) * 2)
    with pytest.raises(HawkStereoError, match="swap the left and right"):
        make_rectifier(synthetic_raw(T=np.array([0.1, 0.0, 0.0])))
    with pytest.raises(HawkStereoError, match="vertical"):
        make_rectifier(synthetic_raw(T=np.array([0.0, 0.1, 0.0])))


def sift_vertical_offset(left: np.ndarray, right: np.ndarray) -> float:
    """Median |dy| of SIFT matches that pass the ratio test and a RANSAC fundamental matrix."""
    sift = cv2.SIFT_create(nfeatures=2000)
    kp1, des1 = sift.detectAndCompute(left, None)
    kp2, des2 = sift.detectAndCompute(right, None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(des1, des2, k=2) if m.distance < 0.75 * n.distance]
    p1 = np.float32([kp1[m.queryIdx].pt for m in good])
    p2 = np.float32([kp2[m.trainIdx].pt for m in good])
    _, inliers = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, 1.0, 0.999)
    inliers = inliers.ravel().astype(bool)
    assert inliers.sum() > 50
    return float(np.median(np.abs(p1[inliers, 1] - p2[inliers, 1])))


def euroc_frames(count: int):
    mav0 = shared("euroc_V1_01_easy_micro", "mav0")
    names = sorted(p.name for p in (mav0 / "cam0" / "data").glob("*.png"))[:count]
    return mav0, [
        (cv2.imread(str(mav0 / "cam0" / "data" / n), 0), cv2.imread(str(mav0 / "cam1" / "data" / n), 0)) for n in names
    ]


def test_euroc_rectification_aligns_rows():
    mav0, frames = euroc_frames(4)
    rect = make_rectifier(load_raw_calibration(mav0))
    before = [sift_vertical_offset(left, right) for left, right in frames]
    after = [sift_vertical_offset(*rectify_pair(rect, left, right)) for left, right in frames]
    print(f"EuRoC median vertical offset: before {np.round(before, 2)} px, after {np.round(after, 3)} px")
    assert max(after) < 0.5
    assert min(before) > 2.0  # the raw pair is visibly off, so the check above can fail
    assert rect.calib.baseline_m == pytest.approx(0.110, abs=0.002)
    t = rect.T_body_rect_left
    assert t.shape == (4, 4) and np.allclose(t[3], [0, 0, 0, 1])
    assert np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-9) and np.linalg.det(t[:3, :3]) == pytest.approx(1)
    # the rectified camera sits where the original left camera is; only its orientation changes
    np.testing.assert_allclose(t[:3, 3], rect.raw.T_body_left[:3, 3])


def test_load_raw_calibration_spellings(tmp_path):
    mav0 = shared("euroc_V1_01_easy_micro", "mav0")
    left, right = mav0 / "cam0" / "sensor.yaml", mav0 / "cam1" / "sensor.yaml"
    pair = load_raw_calibration(f"{left},{right}")
    for other in (load_raw_calibration(mav0), load_raw_calibration(mav0.parent), load_kalibr_pair(left, right)):
        np.testing.assert_allclose(other.T, pair.T)
    assert pair.K_left[0, 0] == 458.654 and pair.dist_right.size == 4
    bad = tmp_path / "fisheye.yaml"
    bad.write_text(left.read_text().replace("radial-tangential", "equidistant"))
    with pytest.raises(HawkStereoError, match="equidistant.*not supported"):
        load_kalibr_pair(bad, right)
    with pytest.raises(HawkStereoError, match="not found"):
        load_raw_calibration(tmp_path / "missing.yaml")


def write_cv_stereo(path, raw: RawStereoCalibration, skip=(), names=("K1", "D1", "K2", "D2")):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", raw.size[0])
    fs.write("image_height", raw.size[1])
    for key, value in zip(
        names + ("R", "T"), (raw.K_left, raw.dist_left, raw.K_right, raw.dist_right, raw.R, raw.T.reshape(3, 1))
    ):
        if key not in skip:
            fs.write(key, value)
    fs.release()


@pytest.mark.parametrize("suffix,names", [(".yaml", ("K1", "D1", "K2", "D2")), (".xml", ("M1", "D1", "M2", "D2"))])
def test_opencv_yaml_round_trip_and_bad_values(tmp_path, suffix, names):
    raw = synthetic_raw()
    path = tmp_path / f"stereo{suffix}"
    write_cv_stereo(path, raw, names=names)
    back = load_raw_calibration(path)
    assert back.size == raw.size and back.T.shape == (3,) and back.T_body_left is None
    for field in ("K_left", "dist_left", "K_right", "dist_right", "R", "T"):
        np.testing.assert_allclose(getattr(back, field), getattr(raw, field), err_msg=field)
    K_nan = raw.K_left.copy()
    K_nan[0, 0] = np.nan
    nan_file = tmp_path / f"nan{suffix}"
    fs = cv2.FileStorage(str(nan_file), cv2.FILE_STORAGE_WRITE)
    for key, value in zip(names + ("R", "T"), (K_nan, raw.dist_left, raw.K_right, raw.dist_right, raw.R, raw.T)):
        fs.write(key, value)
    fs.write("size", np.array([752, 480], np.float64))
    fs.release()
    with pytest.raises(HawkStereoError, match=f"{nan_file.name}.*K_left.*non-finite"):
        load_opencv_stereo_yaml(nan_file)
    no_d2 = tmp_path / f"no_d2{suffix}"
    write_cv_stereo(no_d2, raw, skip=("D2",), names=names)
    with pytest.raises(HawkStereoError, match=f"{no_d2.name} lacks 'D2'"):
        load_opencv_stereo_yaml(no_d2)


def test_cli_depth_with_rectify(tmp_path, capsys):
    mav0 = shared("euroc_V1_01_easy_micro", "mav0")
    name = sorted(p.name for p in (mav0 / "cam0" / "data").glob("*.png"))[0]
    left, right = str(mav0 / "cam0" / "data" / name), str(mav0 / "cam1" / "data" / name)
    out = tmp_path / "out"
    assert main(["depth", left, right, "--rectify", str(mav0), "--out", str(out)]) == 0
    for file in ("disparity.pfm", "depth.npy", "cloud.ply", "summary.json"):
        assert (out / file).is_file(), file
    summary = json.loads((out / "summary.json").read_text())
    assert summary["calibration"]["baseline_m"] == pytest.approx(0.110, abs=0.002)
    assert 0.5 < summary["median_depth_m"] < 10  # a room a few metres deep
    capsys.readouterr()
    assert (
        main(["depth", left, right, "--rectify", str(mav0), "--calib", str(mav0 / "body.yaml"), "--out", str(out)]) == 2
    )
    assert "one of" in capsys.readouterr().err
    # without a calibration a pair is matched as rectified (issue 19): this raw one is refused by the check
    assert main(["depth", left, right, "--preset", "fast", "--out", str(tmp_path / "raw")]) == 2
    err = capsys.readouterr().err
    assert "does not look rectified" in err and "--rectify" in err and len(err.strip().splitlines()) == 1
    # past the check: the disparity only, and one line saying depth needs a calibration
    args = ["depth", left, right, "--preset", "fast", "--no-check-rectified", "--out", str(tmp_path / "raw")]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "--calib" in err and "--rectify" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "raw" / "disparity.pfm").is_file() and not (tmp_path / "raw" / "depth.npy").exists()
