"""Orchard rows from the trunks a map found: row lines, row and tree spacing, missing trees, and per-tree height
and canopy width where the map sees them (issue 18, item 4). Writes ``rows.csv`` and ``trees.json``.

Rows are taken as parallel straight lines (a planting's rows are). Their direction is the one along which the
trunks' across-row offsets bunch most tightly: each pair of trunks within ``pair_reach_m`` votes with a Gaussian
of its across-row separation (a Hough transform over directions with the offsets' density as the accumulator;
near pairs only, so a row that bends over tens of metres still votes for its local direction). The offsets are
then split into rows where consecutive ones differ by more than ``row_gap_m``, and the direction is refined by
total least squares over every row of at least 2 trunks at once (each centred on its own mean).

A tree is missing where a row's gap between neighbouring trunks is at least 1.5x its spacing (a gap of about 2x);
``round(gap / spacing) - 1`` trees are placed evenly in it, up to 3 (a longer gap is a stretch the map did not
see, counted as a long gap). The spacing is the median of the row's steps where at least 3 of them agree with it
within 25 %, else the same over all rows' steps; with neither, no tree is called missing (a stray pair, a false
trunk beside a true one, would set a spacing that fills every gap). A trunk the detector missed looks exactly
like a missing tree: on a map the count is an upper bound, scored against the gaps of the true trunks where
there is truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROWS_HEADER = (
    "row,n_trees,direction_deg,offset_m,x_start,y_start,x_end,y_end,length_m,tree_spacing_median_m,missing_trees,"
    "spacing_to_next_row_m"
)


MOST_MISSING_IN_A_GAP = 3


@dataclass(frozen=True)
class Row:
    offset_m: float  # across-row coordinate (along the normal) of the line
    members: tuple  # indices of its trunks, in order along the row
    along_m: tuple  # their positions along the row
    spacing_m: float | None  # the spacing the missing trees are judged by (None: not established, none judged)
    missing: tuple = ()  # ((x, y, after_index, before_index), ...)
    long_gaps: int = 0  # gaps of more than MOST_MISSING_IN_A_GAP trees, not filled


@dataclass
class RowLayout:
    direction: np.ndarray | None  # unit x-y vector along the rows (None: fewer than 2 trunks)
    rows: list[Row] = field(default_factory=list)
    lone: list[int] = field(default_factory=list)  # trunks in no row of 2 or more
    reason: str = ""  # why no row was found

    @property
    def normal(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])

    def direction_deg(self) -> float | None:
        """Azimuth of the rows from +x, 0..180 deg (a row has no forward)."""
        return None if self.direction is None else float(np.degrees(np.arctan2(self.direction[1], self.direction[0])))

    def row_spacings(self) -> list[float]:
        """Across-row distance between neighbouring rows, in order of offset."""
        return [float(b.offset_m - a.offset_m) for a, b in zip(self.rows, self.rows[1:])]

    def missing_xy(self) -> np.ndarray:
        return np.array([m[:2] for r in self.rows for m in r.missing], np.float64).reshape(-1, 2)


def _direction_votes(xy: np.ndarray, pair_reach_m: float, kernel_m: float, step_deg: float = 0.25):
    """(angles in rad, votes): the Gaussian-weighted agreement of near pairs' across-row offsets per direction."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(xy).query_pairs(pair_reach_m, output_type="ndarray")
    angles = np.radians(np.arange(0.0, 180.0, step_deg))
    if not len(pairs):
        return angles, np.zeros(len(angles))
    diff = xy[pairs[:, 1]] - xy[pairs[:, 0]]
    normals = np.stack([-np.sin(angles), np.cos(angles)])  # 2 x A, the normal of the direction at each angle
    votes = np.exp(-0.5 * ((diff @ normals) / kernel_m) ** 2).sum(axis=0)
    return angles, votes


def _split(offsets: np.ndarray, row_gap_m: float) -> list[np.ndarray]:
    order = np.argsort(offsets)
    cuts = np.flatnonzero(np.diff(offsets[order]) > row_gap_m) + 1
    return np.split(order, cuts)


def _refine(xy: np.ndarray, groups: list[np.ndarray], direction: np.ndarray) -> np.ndarray:
    """Total least squares over all rows of 2 or more at once: the common direction of the centred rows."""
    centred = [xy[g] - xy[g].mean(axis=0) for g in groups if len(g) >= 2]
    if not centred:
        return direction
    d = np.linalg.svd(np.vstack(centred), full_matrices=False)[2][0]
    return d if d @ direction >= 0 else -d


def _canonical(d: np.ndarray) -> np.ndarray:
    """The direction with azimuth in [0, 180) deg."""
    d = d / np.linalg.norm(d)
    return -d if d[1] < 0 or (d[1] == 0 and d[0] < 0) else d


def fit_rows(
    xy, *, row_gap_m: float = 1.0, pair_reach_m: float = 8.0, kernel_m: float = 0.25, gap_ratio: float = 1.5
) -> RowLayout:
    """Rows of the trunk positions ``xy`` (Nx2, metres). See the module docstring."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return RowLayout(None, [], list(range(len(xy))), f"{len(xy)} trunk(s): a row needs at least 2")
    angles, votes = _direction_votes(xy, pair_reach_m, kernel_m)
    if not votes.any():
        return RowLayout(None, [], list(range(len(xy))), f"no two trunks within {pair_reach_m:g} m of each other")
    best = angles[int(np.argmax(votes))]
    direction = np.array([np.cos(best), np.sin(best)])
    for _ in range(2):  # the split depends on the direction and the refined direction on the split
        normal = np.array([-direction[1], direction[0]])
        groups = _split(xy @ normal, row_gap_m)
        direction = _refine(xy, groups, direction)
    direction = _canonical(direction)
    layout = RowLayout(direction)
    normal = layout.normal
    rows = [g for g in groups if len(g) >= 2]
    layout.lone = sorted(int(i) for g in groups if len(g) < 2 for i in g)
    if not rows:
        layout.reason = f"no 2 of the {len(xy)} trunks lie on one row line (within {row_gap_m:g} m across)"
        return layout
    pooled = _regular_spacing(np.concatenate([np.diff(np.sort(xy[g] @ direction)) for g in rows]))
    for g in sorted(rows, key=lambda g: float(np.median(xy[g] @ normal))):
        t = xy[g] @ direction
        order = np.argsort(t)
        g, t = g[order], t[order]
        spacing = _regular_spacing(np.diff(t)) or pooled
        offset = float(np.median(xy[g] @ normal))
        missing, long_gaps = _missing(g, t, spacing, direction, normal * offset, gap_ratio)
        members, along = tuple(int(i) for i in g), tuple(float(v) for v in t)
        layout.rows.append(Row(offset, members, along, spacing, tuple(missing), long_gaps))
    return layout


def _regular_spacing(steps: np.ndarray) -> float | None:
    """The median step where at least 3 steps agree with it within 25 %: a planting's spacing, not a stray pair
    (a false trunk beside a true one) or a few gaps."""
    if len(steps) < 3:
        return None
    m = float(np.median(steps))
    return m if np.count_nonzero(np.abs(steps - m) <= 0.25 * m) >= 3 else None


def _missing(g, t, spacing, direction, base, gap_ratio, most: int = MOST_MISSING_IN_A_GAP):
    """Missing trees in the gaps of one row (trunks ``g`` at positions ``t`` along it), and the gaps too long to
    fill (more than ``most`` trees: a stretch the map did not see rather than dead trees)."""
    if spacing is None:
        return [], 0
    missing, long_gaps = [], 0
    for k, step in enumerate(np.diff(t)):
        if step < gap_ratio * spacing:
            continue
        n = max(int(round(step / spacing)) - 1, 1)
        if n > most:
            long_gaps += 1
            continue
        for j in range(1, n + 1):
            p = direction * (t[k] + j * step / (n + 1)) + base
            missing.append((float(p[0]), float(p[1]), int(g[k]), int(g[k + 1])))
    return missing, long_gaps


def tree_measures(
    trunks_xyz: np.ndarray,
    points: np.ndarray,
    *,
    direction: np.ndarray | None = None,
    reach_m: float = 1.5,
    canopy_from_m: float = 0.85,
    min_points: int = 30,
) -> list[dict]:
    """Per trunk (x, y, z_base rows): height and canopy width from the map points above and around it.

    A map point belongs to its nearest trunk in x-y, within ``reach_m``. Height is the 98th percentile of their
    heights above the trunk's base; canopy width the 5-95th percentile extent across and along the row
    (``direction``; x and y without one) of the points from ``canopy_from_m`` up (above the trunk band). A stereo
    map sees a tree from the path's side, so the width is a lower bound where the far side is hidden; None where
    fewer than ``min_points`` points are there."""
    from scipy.spatial import cKDTree

    t = np.asarray(trunks_xyz, np.float64).reshape(-1, 3)
    out = [{"height_m": None, "canopy_across_m": None, "canopy_along_m": None, "canopy_points": 0} for _ in t]
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if not len(t) or not len(p):
        return out
    dist, owner = cKDTree(t[:, :2]).query(p[:, :2], distance_upper_bound=reach_m)
    near = np.isfinite(dist)
    p, owner = p[near], owner[near]
    along = np.array([1.0, 0.0]) if direction is None else np.asarray(direction, np.float64)
    across = np.array([-along[1], along[0]])
    order = np.argsort(owner, kind="stable")
    bounds = np.searchsorted(owner[order], np.arange(len(t) + 1))
    for i in range(len(t)):
        q = p[order[bounds[i] : bounds[i + 1]]]
        h = q[:, 2] - t[i, 2]
        crown = q[h >= canopy_from_m]
        out[i]["canopy_points"] = int(len(crown))
        if len(crown) < min_points:
            continue
        out[i]["height_m"] = float(np.percentile(h, 98))
        lo, hi = np.percentile(crown[:, :2] @ np.stack([across, along], axis=1), [5, 95], axis=0)
        out[i]["canopy_across_m"], out[i]["canopy_along_m"] = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    return out


def analyse(trunks, points) -> tuple[RowLayout, list[dict]]:
    """Rows and per-tree measures of `trunks.Trunk` detections over the map ``points``."""
    txyz = np.array([[t.x, t.y, t.z_base] for t in trunks], np.float64).reshape(-1, 3)
    layout = fit_rows(txyz[:, :2])
    return layout, tree_measures(txyz, points, direction=layout.direction)


def _row_of(layout: RowLayout) -> dict[int, int]:
    return {i: r for r, row in enumerate(layout.rows) for i in row.members}


def rows_summary(layout: RowLayout, trees: list[dict]) -> dict:
    """map.json's ``rows``: what was found, or why not."""
    spacing = layout.row_spacings()
    tree_steps = [s for r in layout.rows for s in np.diff(r.along_m)]
    info = {
        "rows": len(layout.rows),
        "direction_deg": layout.direction_deg(),
        "row_spacing_m": {"median": float(np.median(spacing)) if spacing else None, "each": spacing},
        "tree_spacing_median_m": float(np.median(tree_steps)) if tree_steps else None,
        "trees_in_rows": sum(len(r.members) for r in layout.rows),
        "trunks_in_no_row": len(layout.lone),
        "missing_trees": int(len(layout.missing_xy())),
        "long_gaps": sum(r.long_gaps for r in layout.rows),
        "rows_without_spacing": sum(r.spacing_m is None for r in layout.rows),
        "trees_measured": sum(t["height_m"] is not None for t in trees),
    }
    if layout.reason:
        info["reason"] = layout.reason
    elif len(layout.rows) < 2:
        info["reason"] = "one row found: no row spacing"
    return info


def write_rows(out: Path, trunks, layout: RowLayout, trees: list[dict]) -> None:
    """``rows.csv`` (ROWS_HEADER, the header alone when no row was found) and ``trees.json`` (every trunk of
    trunks.csv by its row there, with its row, position along it and measures; the missing trees)."""
    from hawkstereo.imageio import atomic_write_text, write_json

    out = Path(out)
    spacing = layout.row_spacings() + [None]
    lines = [ROWS_HEADER]
    for r, (row, next_m) in enumerate(zip(layout.rows, spacing)):
        ends = [layout.direction * a + layout.normal * row.offset_m for a in (row.along_m[0], row.along_m[-1])]
        cells = [r, len(row.members), layout.direction_deg(), row.offset_m, *ends[0], *ends[1]]
        cells += [row.along_m[-1] - row.along_m[0], row.spacing_m, len(row.missing), next_m]
        lines.append(",".join("" if c is None else f"{c:.4f}" if isinstance(c, float) else str(c) for c in cells))
    atomic_write_text(out / "rows.csv", "\n".join(lines) + "\n")
    row_of = _row_of(layout)
    along = {i: a for row in layout.rows for i, a in zip(row.members, row.along_m)}
    doc = {
        "row_direction_deg": layout.direction_deg(),
        "row_spacing_m": layout.row_spacings(),
        "reason": layout.reason or None,
        "trees": [
            {"trunk": i, "x": t.x, "y": t.y, "row": row_of.get(i), "along_m": along.get(i), **m}
            for i, (t, m) in enumerate(zip(trunks, trees))
        ],
        "missing": [
            {"row": r, "x": m[0], "y": m[1], "between_trunks": [m[2], m[3]]}
            for r, row in enumerate(layout.rows)
            for m in row.missing
        ],
    }
    write_json(out / "trees.json", doc, indent=1)


def _row_pair_errors(layout: RowLayout, seen: RowLayout, seen_xy: np.ndarray) -> dict:
    """Each found row against the nearest true row (offsets along the found rows' normal), and each spacing of
    neighbouring found rows against that of their true rows: a row the map missed between two leaves the
    spacing comparable."""
    offsets = np.array([float(np.median(seen_xy[list(r.members)] @ layout.normal)) for r in seen.rows])
    match = [int(np.argmin(np.abs(offsets - r.offset_m))) for r in layout.rows]
    offset_err = [abs(offsets[k] - r.offset_m) for k, r in zip(match, layout.rows)]
    spacing_err = [s - (offsets[b] - offsets[a]) for s, a, b in zip(layout.row_spacings(), match, match[1:]) if a != b]
    return {
        "row_offset_error_median_m": float(np.median(offset_err)),
        "row_spacing_error_m": {
            "median_abs": float(np.median(np.abs(spacing_err))) if spacing_err else None,
            "each": [float(e) for e in spacing_err],
        },
    }


def score_rows(layout: RowLayout, truth_xy, visible=None, *, match_m: float = 1.0) -> dict:
    """Found rows against the truth: direction and row spacing against the rows of the true trunks the camera
    saw (`fit_rows` on them: a planting's rows lean and bend, so over the stretch seen), and the true gaps (the
    same rule on all true trunks, both neighbours seen) that a found missing tree lies within ``match_m`` of. A
    found missing tree with no true gap near it is a trunk the map missed."""
    from scipy.optimize import linear_sum_assignment

    truth_xy = np.asarray(truth_xy, np.float64).reshape(-1, 2)
    vis = np.ones(len(truth_xy), bool) if visible is None else np.asarray(visible, bool)
    seen = fit_rows(truth_xy[vis])
    score = {"truth_rows_seen": len(seen.rows), "rows": len(layout.rows)}
    if layout.direction is not None and seen.direction is not None:
        cos = abs(float(layout.direction @ seen.direction))
        score["direction_error_deg"] = float(np.degrees(np.arccos(min(cos, 1.0))))
    true_spacing, found_spacing = seen.row_spacings(), layout.row_spacings()
    score["row_spacing_truth_m"] = float(np.median(true_spacing)) if true_spacing else None
    score["row_spacing_found_m"] = float(np.median(found_spacing)) if found_spacing else None
    if layout.rows and seen.rows:
        score.update(_row_pair_errors(layout, seen, truth_xy[vis]))
    truth = fit_rows(truth_xy)
    gaps = np.array([m[:2] for r in truth.rows for m in r.missing if vis[m[2]] and vis[m[3]]]).reshape(-1, 2)
    found = layout.missing_xy()
    dist = np.hypot(*(found[:, None, :] - gaps[None, :, :]).transpose(2, 0, 1))
    rows, cols = linear_sum_assignment(np.where(dist <= match_m, dist, 1e6))
    hits = int((dist[rows, cols] <= match_m).sum()) if dist.size else 0
    score["missing"] = {
        "truth": len(gaps),
        "found": len(found),
        "matched": hits,
        "share_found": hits / len(gaps) if len(gaps) else None,
        "found_not_in_truth": len(found) - hits,
    }
    return score
