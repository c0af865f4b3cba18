"""Loop closure (mapping/loops.py) as the odometry drives it: the keyframe poses handed to the detector, guided
verification, the odometry gate against repeated places, and the chain covariance those use."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from hawkstereo.transforms import invert, make_pose
from room import render_pair, rig_pose, room_calib, texture


def angle_deg(T: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(T[:3, :3]).magnitude()))


def run_detector(truth, odometry, pairs, config=None):
    """Keyframes added as the odometry adds them: each with the (drifted) keyframe poses known so far."""
    from hawkstereo.mapping.loops import LoopConfig, LoopDetector

    detector = LoopDetector(room_calib(), config or LoopConfig())
    for k in range(len(truth)):
        detector.add(k, k, *pairs[k], poses={j: odometry[j] for j in range(k + 1)})
    return detector


def test_a_loop_removes_an_injected_drift():
    """Keyframes round a 1.5 m circle and 8 deg past the start, their poses drifted by 2 deg of yaw and 0.14 m
    (1.5 % of the 9.4 m path). The revisits (the last keyframes against the first) are found, their measured
    poses are the true relative poses (exact renders: within 1 cm and 0.1 deg; measured 3.3 and 2.7 mm), none
    other is accepted, and the graph takes the end's drift and the worst keyframe's to under a quarter (measured
    0.139 -> 0.005 m and 0.161 -> 0.015 m)."""
    calib, tex = room_calib(), texture()
    angles = np.radians(np.append(np.arange(0, 360, 16), 368))
    truth = [rig_pose(1.5 * np.cos(a) - 1.5, 1.5 * np.sin(a), np.degrees(a) + 90) for a in angles]
    share = np.linspace(0, 1, len(truth))
    drift = [
        make_pose(Rotation.from_euler("z", 2 * s, degrees=True).as_matrix(), [0.12 * s, -0.08 * s, 0]) for s in share
    ]
    drifted = {k: drift[k] @ T for k, T in enumerate(truth)}
    detector = run_detector(truth, drifted, [render_pair(T, calib, tex) for T in truth])
    corrected, report = detector.close(drifted, list(range(len(truth))))
    accepted = report["accepted"]
    assert accepted and all(x["frame"] >= 21 and x["match_frame"] <= 1 for x in accepted)
    for x in accepted:
        error = invert(invert(truth[x["match_frame"]]) @ truth[x["frame"]]) @ np.array(x["match_from_current"])
        assert np.linalg.norm(error[:3, 3]) < 0.01 and angle_deg(error) < 0.1
    last = len(truth) - 1
    before = np.linalg.norm(drifted[last][:3, 3] - truth[last][:3, 3])
    after = np.linalg.norm(corrected[last][:3, 3] - truth[last][:3, 3])
    assert after < before / 4
    worst_before = max(np.linalg.norm(drifted[k][:3, 3] - truth[k][:3, 3]) for k in drifted)
    worst_after = max(np.linalg.norm(corrected[k][:3, 3] - truth[k][:3, 3]) for k in corrected)
    assert worst_after < worst_before / 4


def test_a_place_that_looks_alike_is_not_a_loop():
    """A straight sideways drive along a wall, 0.5 m a keyframe; the last keyframe sees exactly what the first
    saw (the same images: a repeated place, as the rows of an orchard repeat) while the odometry puts it 5.5 m
    away. The odometry gate keeps it from being a candidate at all; with the gate opened, the images verify
    (hundreds of landmarks re-found) and the consistency test against the odometry rejects the loop."""
    from hawkstereo.mapping.loops import CHI2_6DOF_999, LoopConfig

    calib, tex = room_calib(), texture()
    truth = [rig_pose(-3 + 0.5 * k, 0, 90) for k in range(12)]
    pairs = [render_pair(T, calib, tex) for T in truth]
    pairs[-1] = pairs[0]
    odometry = dict(enumerate(truth))
    gated = run_detector(truth, odometry, pairs)
    # keyframes 9, 10 and 11 had 1, 2 and 3 older ones (0-2), none verified
    assert not gated.loops and not gated.rejected and gated.out_of_reach == 6
    corrected, report = gated.close(odometry, list(range(12)))
    assert not report["accepted"] and report["candidates_out_of_reach"] == 6
    opened = run_detector(truth, odometry, pairs, dataclasses.replace(LoopConfig(), overlap_depth_share=1e9))
    assert [x["match_frame"] for x in opened.loops] == [0] and opened.loops[0]["inliers"] >= 200
    corrected, report = opened.close(odometry, list(range(12)))
    assert not report["accepted"]
    (wrong,) = [x for x in report["rejected"] if x["match_frame"] == 0 and "odometry" in x["reason"]]
    assert wrong["odometry_chi2"] > CHI2_6DOF_999
    for k in odometry:
        np.testing.assert_allclose(corrected[k], odometry[k])


def test_chain_covariance_of_a_straight_drive():
    """n equal steps straight ahead (camera z), no turn: the relative pose's covariance is n step variances along
    the path, and across it the rotation noise of each step times its lever arm to the end, squared, on top."""
    from hawkstereo.mapping.loops import LoopConfig, chain_covariances

    config, n, d = LoopConfig(), 10, 0.4
    poses = {k: make_pose(np.eye(3), [0, 0, d * k]) for k in range(n + 1)}
    covs = chain_covariances(poses, n, config)
    sigma_r = config.odometry_sigma_rad
    sigma_t = config.odometry_sigma_min_m + config.odometry_sigma_rel * d
    levers = d * np.arange(n)  # from the end of each step to the last keyframe
    cov = covs[0]
    np.testing.assert_allclose(np.diag(cov)[:3], n * sigma_r**2)
    np.testing.assert_allclose(cov[5, 5], n * sigma_t**2)  # along the path
    np.testing.assert_allclose(cov[3, 3], n * sigma_t**2 + sigma_r**2 * np.sum(levers**2))  # across it
    np.testing.assert_allclose(covs[n - 1], np.diag([sigma_r**2] * 3 + [sigma_t**2] * 3), atol=1e-15)
