"""Tree trunks in a fused orchard map, and their score against truth (method.md section 7).

A trunk is found as the points in a height band above the ground plane (below the crown,
above the grass), clustered in x-y, with a robust circle fit in x-y (world frame,
metres, z up; trunks are taken as vertical). Stereo maps see one side of a trunk (an arc of
60-120 deg) with depth noise along the viewing ray, so the circle fit falls back to the
cluster's centroid when the arc cannot carry a circle.

Truth tables (``read_trunks_csv``) are numpy record arrays with fields ``x, y, z_base, radius``
(``t.x`` or ``t["x"]``); ``score_trunks`` also takes a plain float array with those 4 columns.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import atomic_write_text

FIELDS = ("x", "y", "z_base", "radius")


CSV_HEADER = "x,y,z_base,radius,lean_deg,n_points,n_frames,confidence"
# issue 18's targets count the visible trunks within this distance of the path (precision >= 0.9, recall >= 0.6,
# median position error <= 5 cm, radius error <= 2 cm)
NEAR_PATH_M = 10.0


@dataclass(frozen=True)
class Trunk:
    x: float
    y: float
    z_base: float
    radius: float
    n_points: int
    lean_deg: float = 0.0  # the axis through the band's lower and upper halves, from vertical
    n_frames: int = 0  # frames that saw its best-seen voxel (a lower bound of the frames that saw it)
    confidence: float = 0.0  # share of the band's 5 cm height slices that hold its points


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise HawkStereoError(f"points must be an Nx3 array (world frame, metres), got shape {p.shape}")
    return p[np.isfinite(p).all(axis=1)]


def _lstsq_plane(p: np.ndarray) -> np.ndarray:
    centre = p.mean(axis=0)
    normal = np.linalg.svd(p - centre, full_matrices=False)[2][-1]
    normal = normal if normal[2] > 0 else -normal
    return np.append(normal, -normal @ centre)


def fit_ground_plane(points: np.ndarray, distance_m: float = 0.1, low_percentile: float = 30.0) -> np.ndarray:
    """Plane (a, b, c, d), unit normal up (c > 0): RANSAC on the lowest points, then least squares."""
    import open3d as o3d

    p = _points(points)
    if len(p) < 50:
        raise HawkStereoError(f"ground plane needs at least 50 finite points, got {len(p)}")
    # The ground is the lowest surface; the crown and trunks would pull RANSAC off it.
    low = p[p[:, 2] <= np.percentile(p[:, 2], low_percentile)]
    o3d.utility.random.seed(0)  # same map, same plane
    model, inliers = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(low)).segment_plane(distance_m, 3, 1000)
    if len(inliers) < 10:
        raise HawkStereoError(f"no ground plane among the lowest {len(low)} points (distance_m={distance_m})")
    plane = np.asarray(model, dtype=np.float64) / np.linalg.norm(model[:3])
    # Refine on every point near the plane (the percentile cut is uneven on a tilted field).
    for _ in range(2):
        near = p[np.abs(p @ plane[:3] + plane[3]) <= distance_m]
        plane = _lstsq_plane(near)
    if plane[2] < 0.7:
        raise HawkStereoError(f"ground plane normal {plane[:3].round(3)} is more than 45 deg from vertical")
    return plane


def _circle(xy: np.ndarray, max_radius: float) -> tuple[float, float, float]:
    """Centre and radius: RANSAC circle when the arc supports it, else centroid + spread."""
    from scipy.optimize import least_squares
    from skimage.measure import CircleModel, ransac

    centroid = xy.mean(axis=0)
    if len(xy) > 2000:  # RANSAC scores every point per trial; 2000 are plenty
        xy = xy[np.random.default_rng(0).choice(len(xy), 2000, replace=False)]
    model, inliers = ransac(xy, CircleModel, min_samples=3, residual_threshold=0.03, max_trials=200, rng=0)
    if model is not None and inliers.mean() > 0.5:
        # CircleModel is an algebraic fit, biased small on short noisy arcs; refine geometrically
        # (robust loss: leftover crown or grass points in the cluster).
        fun = lambda q: np.hypot(xy[:, 0] - q[0], xy[:, 1] - q[1]) - q[2]  # noqa: E731
        cx, cy, r = least_squares(fun, [*model.center, model.radius], loss="soft_l1", f_scale=0.03).x
        u = xy - (cx, cy)
        # mean resultant length of the directions: 1 = a point, 0 = the full circle
        arc = np.linalg.norm((u / np.linalg.norm(u, axis=1, keepdims=True)).mean(axis=0))
        # An arc's centroid lies inside its circle; a short arc (< ~50 deg) or a huge circle is noise.
        if 0.02 <= r <= max_radius and arc < 0.97 and np.hypot(cx - centroid[0], cy - centroid[1]) <= r:
            return float(cx), float(cy), float(r)
    # Fallback: centroid (biased ~0.8 r toward the viewer for a 120 deg arc); a visible arc of
    # 120-180 deg has sqrt(trace(cov)) ~ 0.56-0.7 r, so r ~ 1.5 of it (noise inflates it).
    r = 1.5 * float(np.sqrt(np.trace(np.cov(xy.T))))
    return float(centroid[0]), float(centroid[1]), float(np.clip(r, 0.03, max_radius))


def _ray_fit(
    xy: np.ndarray, viewpoints: np.ndarray, max_radius: float, weights: np.ndarray | None = None
) -> tuple[float, float, float]:
    """Centre and radius of a trunk seen by a stereo camera from ``viewpoints`` (x-y of the trajectory).

    Stereo depth noise lies along the viewing ray (tens of cm at 5 m) while the lateral position is
    good to a pixel (1 cm), so a circle fit to a smeared arc fails. Across the ray, the visible half
    spans the diameter: r = (95th - 5th percentile of the lateral offsets) / 1.8 (a half-circle seen
    front-on puts points uniformly across it). Along the ray the noise is symmetric about the front
    surface, whose mean lies pi/4 r in front of the centre. ``weights``: per point (its inverse variance, or
    the frames that saw its voxel), for the centroid, the percentiles and the median.
    """
    w = np.ones(len(xy)) if weights is None else np.asarray(weights, np.float64)
    centroid = np.average(xy, axis=0, weights=w)
    view = viewpoints[np.argmin(np.hypot(*(viewpoints - centroid).T))]
    along = (centroid - view) / max(np.hypot(*(centroid - view)), 1e-6)
    across = np.array([-along[1], along[0]])
    lateral, depth = (xy - centroid) @ across, (xy - centroid) @ along
    lo, hi = np.percentile(lateral, [5, 95], weights=w, method="inverted_cdf")
    r = float(np.clip((hi - lo) / 1.8, 0.02, max_radius))
    mid = np.percentile(depth, 50, weights=w, method="inverted_cdf")
    centre = centroid + across * (lo + hi) / 2 + along * (mid + np.pi / 4 * r)
    return float(centre[0]), float(centre[1]), r


def detect_trunks(
    points: np.ndarray,
    *,
    band_m: tuple[float, float] = (0.25, 0.85),
    cluster_eps_m: float = 0.25,
    min_points: int = 30,
    max_radius_m: float = 0.35,
    ground: np.ndarray | None = None,
    viewpoints: np.ndarray | None = None,
    local_ground=None,
    frames: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> list[Trunk]:
    """Trunks from points in the height band ``band_m`` above the ground, sorted by (x, y).

    ``viewpoints``: the camera positions (Nx2 or Nx3) the map was seen from; with them a trunk is
    fitted across and along the viewing ray (`_ray_fit`), which stereo's range-dependent depth
    noise needs; without them (a cloud of unknown origin), by a robust circle fit.

    ``local_ground`` (an `occupancy.LocalGround`): heights are taken above the ground of each
    neighbourhood instead of one plane (slopes, uneven rows); ``frames``: per point, the frames that saw it;
    ``weights``: per point, its inverse variance (`MapResult.weight`), which the fit weighs it by (else by
    ``frames``: the mean of n measurements)."""
    import open3d as o3d

    raw = np.asarray(points, dtype=np.float64)
    p = _points(points)
    finite = np.isfinite(raw).all(axis=1) if raw.ndim == 2 else None
    seen = None if frames is None or finite is None or len(frames) != len(raw) else np.asarray(frames)[finite]
    weight = seen if weights is None or finite is None or len(weights) != len(raw) else np.asarray(weights)[finite]
    if local_ground is not None:
        base = local_ground.at
    else:
        plane = fit_ground_plane(p) if ground is None else np.asarray(ground, dtype=np.float64)
        if plane.shape != (4,) or not plane[2] > 0:
            raise HawkStereoError(f"ground must be a plane (a, b, c, d) with c > 0 (fit_ground_plane), got {plane}")
        base = lambda xy: -(plane[0] * xy[:, 0] + plane[1] * xy[:, 1] + plane[3]) / plane[2]  # noqa: E731
    views = None if viewpoints is None else np.asarray(viewpoints, np.float64)[:, :2]
    h = p[:, 2] - base(p[:, :2]) if local_ground is not None else p @ plane[:3] + plane[3]
    keep = (h >= band_m[0]) & (h <= band_m[1])
    p, h = p[keep], h[keep]
    seen = seen[keep] if seen is not None else None
    weight = weight[keep] if weight is not None else None
    if len(p) < min_points:
        return []
    # DBSCAN on raw map points is quadratic in their density (minutes for 1e5 band points), so
    # it links occupied x-y cells (eps/5 wide, z = 0: heights ignored); size is counted in points.
    cell = cluster_eps_m / 5
    occupied, inverse = np.unique(np.floor(p[:, :2] / cell), axis=0, return_inverse=True)
    centres = np.c_[(occupied + 0.5) * cell, np.zeros(len(occupied))]
    labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres)).cluster_dbscan(cluster_eps_m, 3))[
        inverse.ravel()
    ]
    trunks = []
    for label in range(labels.max() + 1):
        idx = labels == label
        if idx.sum() < min_points:
            continue
        xy, hk = p[idx, :2], h[idx]
        # Trunk-like: spans most of the band (a crown's lower edge or a clutter blob does not),
        # and narrow across; along the major axis allow for depth smear along the viewing ray.
        lo, hi = np.percentile(hk, [5, 95])
        if hi - lo < 0.5 * (band_m[1] - band_m[0]):
            continue
        axes = np.linalg.eigh(np.cov(xy.T))[1]
        ext = np.ptp(np.percentile((xy - xy.mean(axis=0)) @ axes, [5, 95], axis=0), axis=0)  # minor, major
        if ext[0] > 2 * max_radius_m or ext[1] > 4 * max_radius_m:
            continue
        # the smear around a stereo trunk is mostly voxels seen twice, from far (docs/map.md, Trunks): weigh each
        # by its inverse variance, which the nearest, most often seen voxels dominate
        w = None if weight is None else np.asarray(weight[idx], np.float64)
        x, y, r = _circle(xy, max_radius_m) if viewpoints is None else _ray_fit(xy, views, max_radius_m, w)
        z_base = float(base(np.array([[x, y]]))[0])
        lean, cover = _lean_and_cover(xy, hk, band_m)
        trunks.append(Trunk(x, y, z_base, r, int(idx.sum()), lean, 0, cover))
        if seen is not None:
            trunks[-1] = replace(trunks[-1], n_frames=int(seen[idx].max()))
    return sorted(trunks, key=lambda t: (t.x, t.y))


def _lean_and_cover(xy: np.ndarray, h: np.ndarray, band_m) -> tuple[float, float]:
    """Lean (deg): the line through the centroids of the band's lower and upper halves; cover: share of the
    band's 5 cm slices holding points. Returned as (lean_deg, confidence)."""
    mid = (band_m[0] + band_m[1]) / 2
    low, high = h < mid, h >= mid
    lean = 0.0
    if low.sum() >= 5 and high.sum() >= 5:
        shift = np.hypot(*(np.median(xy[high], axis=0) - np.median(xy[low], axis=0)))
        lean = float(np.degrees(np.arctan2(shift, np.median(h[high]) - np.median(h[low]))))
    slices = max(int(round((band_m[1] - band_m[0]) / 0.05)), 1)
    held = np.unique(np.clip(((h - band_m[0]) / 0.05).astype(int), 0, slices - 1))
    return lean, float(len(held) / slices)


def write_trunks_csv(path, trunks: list[Trunk]) -> None:
    """``trunks.csv`` (CSV_HEADER), the header alone when there are none."""
    rows = [CSV_HEADER] + [
        f"{t.x:.4f},{t.y:.4f},{t.z_base:.4f},{t.radius:.4f},{t.lean_deg:.2f},{t.n_points},{t.n_frames},"
        f"{t.confidence:.3f}"
        for t in trunks
    ]
    atomic_write_text(Path(path), "\n".join(rows) + "\n")


def read_trunks_csv(path) -> np.recarray:
    """Detections (CSV_HEADER) or synthetic truth (id,x,y,z_base,radius,height); an empty table has 0 rows."""
    path = Path(path)
    try:
        with path.open(newline="") as handle:
            rows = list(csv.DictReader(handle))
        values = [[float(row[f]) for f in FIELDS] for row in rows]
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise HawkStereoError(f"cannot read trunks from {path} (needs columns {','.join(FIELDS)}): {exc}") from None
    return np.rec.fromarrays(np.array(values, dtype=np.float64).reshape(-1, 4).T, names=list(FIELDS))


def _truth_table(truth) -> np.ndarray:
    t = np.asarray(truth)
    if t.dtype.names:
        return np.column_stack([t[f] for f in FIELDS]).astype(np.float64).reshape(-1, 4)
    if t.ndim != 2 or t.shape[1] < 4:
        raise HawkStereoError(f"truth must have columns x, y, z_base, radius, got shape {t.shape}")
    return t[:, :4].astype(np.float64)


def _stat(values, q: float):
    return float(np.percentile(values, q)) if len(values) else None


def score_trunks(
    detected: list[Trunk],
    truth: np.ndarray,
    *,
    origin_xy: tuple[float, float],
    visible: np.ndarray | None = None,
    match_radius_m: float = 0.5,
    path_xy: np.ndarray | None = None,
    near_path_m: float = NEAR_PATH_M,
) -> dict:
    """One-to-one matching (Hungarian on x-y distance) and the distance-from-origin table.

    Detections are matched against all truth trunks; those matched to a trunk outside
    ``visible`` count neither as matched nor as false positives. ``trees`` lists every
    visible trunk (measured_distance_m etc. are None when it was missed). With ``path_xy`` (the
    cameras' x-y), ``targets`` scores issue 18's population: the visible trunks within ``near_path_m``
    of the path (recall, position and radius error over them; precision over every detection).
    """
    from scipy.optimize import linear_sum_assignment

    t = _truth_table(truth)
    vis = np.ones(len(t), bool) if visible is None else np.asarray(visible, bool)
    if vis.shape != (len(t),):
        raise HawkStereoError(f"visible mask has shape {vis.shape}, truth has {len(t)} rows")
    d = np.array([[tr.x, tr.y, tr.radius] for tr in detected], dtype=np.float64).reshape(-1, 3)
    dist = np.hypot(d[:, None, 0] - t[None, :, 0], d[:, None, 1] - t[None, :, 1])
    rows, cols = linear_sum_assignment(np.where(dist <= match_radius_m, dist, 1e6))
    ok = dist[rows, cols] <= match_radius_m
    match = dict(zip(cols[ok], rows[ok]))  # truth row -> detection row
    pairs = [(k, j) for k, j in sorted(match.items()) if vis[k]]
    pos_err = [dist[j, k] for k, j in pairs]
    rad_err = [abs(d[j, 2] - t[k, 3]) for k, j in pairs]
    ox, oy = origin_xy
    trees = []
    for k in np.flatnonzero(vis):
        true_d = float(np.hypot(t[k, 0] - ox, t[k, 1] - oy))
        row = {"id": int(k), "true_distance_m": true_d, "measured_distance_m": None, "error_m": None, "error_pct": None}
        if k in match:
            meas = float(np.hypot(d[match[k], 0] - ox, d[match[k], 1] - oy))
            row.update(measured_distance_m=meas, error_m=meas - true_d, error_pct=100 * abs(meas - true_d) / true_d)
        trees.append(row)
    n_vis = int(vis.sum())
    targets = None
    if path_xy is not None and len(path_xy):
        path = np.asarray(path_xy, np.float64)[:, :2]
        near = vis & (
            np.hypot(t[:, None, 0] - path[None, :, 0], t[:, None, 1] - path[None, :, 1]).min(axis=1) <= near_path_m
        )
        hits = [(k, j) for k, j in sorted(match.items()) if near[k]]
        targets = {
            "near_path_m": near_path_m,
            "visible": int(near.sum()),
            "matched": len(hits),
            "recall": len(hits) / int(near.sum()) if near.any() else None,
            "precision": float(ok.sum()) / len(d) if len(d) else None,  # a detection on any true trunk is right
            "position_error_median_m": _stat([dist[j, k] for k, j in hits], 50),
            "radius_error_median_m": _stat([abs(d[j, 2] - t[k, 3]) for k, j in hits], 50),
        }
    return {
        "truth_visible": n_vis,
        "detected": len(d),
        "matched": len(pairs),
        "detection_rate": len(pairs) / n_vis if n_vis else None,
        "false_positives": int(len(d) - ok.sum()),
        "position_error_m": {"median": _stat(pos_err, 50), "p90": _stat(pos_err, 90)},
        "radius_error_m": {"median": _stat(rad_err, 50)},
        "targets": targets,
        "trees": trees,
    }


def trunks_markdown(score: dict) -> str:
    from hawkstereo.report import markdown_table

    rows = [{k: ("missed" if v is None else v) for k, v in row.items()} for row in score["trees"]]
    table = markdown_table(
        rows,
        ["id", "true_distance_m", "measured_distance_m", "error_m", "error_pct"],
        ["tree", "true distance (m)", "measured (m)", "error (m)", "error (%)"],
        digits=3,
    )
    fmt = lambda v, f: "n/a" if v is None else format(v, f)  # noqa: E731
    pos, rad = score["position_error_m"], score["radius_error_m"]
    summary = (
        f"Matched {score['matched']} of {score['truth_visible']} visible trunks "
        f"(rate {fmt(score['detection_rate'], '.1%')}), {score['detected']} detected, "
        f"{score['false_positives']} false positives; position error median {fmt(pos['median'], '.3f')} m, "
        f"p90 {fmt(pos['p90'], '.3f')} m; radius error median {fmt(rad['median'], '.3f')} m."
    )
    return table + "\n" + summary + "\n"
