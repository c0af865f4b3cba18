"""Orchard layouts, the sun and sky of the three lightings, and Mitsuba scene dictionaries.

World frame: metres, z up, tree rows parallel to +y, the aisle the camera stands in at x = 0
(rows at x = +-row_spacing_m/2, +-3 row_spacing_m/2, ...). Trees have a bark-textured trunk
(cylinder) and a crown of 3-5 leaf-textured ellipsoids. The ground is one large textured
plane; the sky is a procedural environment map and the sun a directional emitter.

Planting: ``orderly`` = regular rows and spacing with small jitter, all trees present;
``disorderly`` = larger position jitter, varied sizes, leaning rows, missing trees.

The ranging target (optional) is a 1.2 m x 1.2 m textured board on a post, centred in the
aisle at camera height, facing -y. A tree of the row at +x beside the board has a large
crown: under the ``mixed`` sun (35 deg, from +x) it shades the board while the aisle around
is sunlit; under ``noon`` (70 deg) the board is in the sun; at ``dusk`` everything is dim.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError


@dataclass(frozen=True)
class SunSky:
    """The illumination of one lighting: a directional sun and a gradient sky."""

    name: str
    sun_elevation_deg: float
    sun_azimuth_deg: float  # 0 = +x (across the rows), 90 = +y (along the rows, ahead)
    sun_irradiance: tuple  # linear RGB
    sky_zenith: tuple
    sky_horizon: tuple
    description: str = ""

    @property
    def sun_direction(self) -> np.ndarray:
        """Unit vector from the scene towards the sun."""
        el, az = math.radians(self.sun_elevation_deg), math.radians(self.sun_azimuth_deg)
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


SUN_SKIES: dict[str, SunSky] = {
    "dusk": SunSky(
        "dusk",
        4.0,
        -120.0,
        (0.08, 0.045, 0.02),
        (0.006, 0.008, 0.014),
        (0.020, 0.014, 0.010),
        "low, dim sun from behind-left; dark, noisy frames at the AE caps",
    ),
    "noon": SunSky(
        "noon",
        65.0,
        -60.0,
        (4.0, 3.85, 3.6),
        (0.25, 0.40, 0.80),
        (0.55, 0.65, 0.80),
        "high bright sun from behind the camera, short hard shadows, bright sky",
    ),
    "mixed": SunSky(
        "mixed",
        35.0,
        -15.0,
        (5.0, 4.7, 4.2),
        (0.06, 0.09, 0.18),
        (0.14, 0.16, 0.20),
        "strong side sun with a dim sky: large, deep shadows across the aisle; the target "
        "board is shaded by the tree beside it",
    ),
}


def sun_sky(name: str) -> SunSky:
    """The sun and sky of the lighting ``name`` (dusk, noon, mixed)."""
    if name not in SUN_SKIES:
        raise HawkStereoError(f"unknown lighting '{name}'; choose one of {', '.join(SUN_SKIES)}")
    return SUN_SKIES[name]


# Trees and the board are in the world frame, every length in metres.


@dataclass(frozen=True)
class Tree:
    x: float
    y: float
    trunk_radius: float
    trunk_height: float  # top of the trunk, where it disappears into the crown
    crown: tuple  # ((cx, cy, cz, rx, ry, rz), ...)


@dataclass(frozen=True)
class Board:
    x: float
    y: float
    z: float  # centre
    size: float = 1.2


@dataclass
class OrchardLayout:
    seed: int
    planting: str
    trees: list = field(default_factory=list)
    board: Board | None = None

    def to_dict(self) -> dict:
        return {
            "seed": self.seed,
            "planting": self.planting,
            "trees": [asdict(t) for t in self.trees],
            "board": None if self.board is None else asdict(self.board),
        }


def make_layout(
    seed: int = 0,
    planting: str = "orderly",
    *,
    n_rows: int = 6,
    row_spacing_m: float = 4.0,
    tree_spacing_m: float = 2.0,
    y_range_m: tuple = (-30.0, 60.0),
    board_y_m: float | None = None,
    board_z_m: float = 1.5,
) -> OrchardLayout:
    """A seeded orchard. ``board_y_m`` places the ranging board's centre at (0, board_y_m, board_z_m)."""
    if planting not in ("orderly", "disorderly"):
        raise HawkStereoError(f"planting must be 'orderly' or 'disorderly', got '{planting}'")
    rng = np.random.default_rng([seed, 7])
    disorder = planting == "disorderly"
    trees = []
    row_xs = [(i - (n_rows - 1) / 2.0) * row_spacing_m for i in range(n_rows)]
    for row_x in row_xs:
        lean = rng.normal(0, 0.015) if disorder else 0.0  # row not quite straight
        phase = rng.uniform(0, tree_spacing_m)
        y = y_range_m[0] + phase
        while y < y_range_m[1]:
            if disorder and rng.random() < 0.12:
                y += tree_spacing_m * rng.uniform(0.8, 1.2)
                continue
            jitter = 0.35 if disorder else 0.06
            tx = row_x + lean * y + rng.normal(0, jitter * 0.5)
            ty = y + rng.normal(0, jitter)
            size = rng.uniform(0.7, 1.3) if disorder else rng.uniform(0.9, 1.1)
            trees.append(_tree(rng, tx, ty, size))
            y += tree_spacing_m * (rng.uniform(0.7, 1.3) if disorder else 1.0)
    board = None
    if board_y_m is not None:
        board = Board(0.0, float(board_y_m), float(board_z_m))
        # Keep the aisle in front of the board clear and put the shade tree beside it.
        half = row_spacing_m / 2
        trees = [t for t in trees if not (abs(t.x) < 1.6 and t.y < board_y_m + 1.0)]
        trees = [t for t in trees if not (abs(t.x - half) < 1.0 and abs(t.y - board_y_m) < 2.5)]
        trees.append(
            Tree(
                x=half + 0.3,
                y=board_y_m + 0.3,
                trunk_radius=0.14,
                trunk_height=2.2,
                crown=(
                    (half + 0.5, board_y_m + 0.3, 3.4, 1.5, 1.4, 1.0),
                    (half - 0.1, board_y_m - 0.3, 3.1, 1.1, 1.1, 0.8),
                    (half + 0.6, board_y_m + 0.9, 2.9, 1.0, 1.0, 0.8),
                ),
            )
        )
    return OrchardLayout(seed=seed, planting=planting, trees=trees, board=board)


def _tree(rng: np.random.Generator, x: float, y: float, size: float) -> Tree:
    trunk_r = 0.07 + 0.04 * size * rng.uniform(0.8, 1.2)
    trunk_h = 1.1 * size * rng.uniform(0.85, 1.15)
    base_r = 1.0 * size
    crown = []
    for _ in range(int(rng.integers(3, 6))):
        cx = x + rng.normal(0, 0.35 * size)
        cy = y + rng.normal(0, 0.35 * size)
        cz = trunk_h + 0.6 * size + rng.uniform(0.0, 0.9 * size)
        r = base_r * rng.uniform(0.55, 0.9)
        crown.append((cx, cy, cz, r * rng.uniform(0.9, 1.1), r * rng.uniform(0.9, 1.1), r * rng.uniform(0.7, 0.95)))
    return Tree(x=x, y=y, trunk_radius=trunk_r, trunk_height=trunk_h + 0.6 * size, crown=tuple(crown))


# ---------------------------------------------------------------- Mitsuba scene


def _bitmap(path: Path, scale_uv: tuple = (1.0, 1.0)):
    from hawkstereo.synth import require_mitsuba

    mi = require_mitsuba()
    return {
        "type": "bitmap",
        "filename": str(path),
        "wrap_mode": "repeat",
        "filter_type": "bilinear",
        "to_uv": mi.ScalarTransform4f().scale([scale_uv[0], scale_uv[1], 1.0]),
    }


def _write_ply(path: Path, vertices: np.ndarray, normals: np.ndarray, uv: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY with positions, normals, texture coordinates and triangles."""
    from hawkstereo.imageio import atomic_write_bytes

    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        "property float u\nproperty float v\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    vert = np.concatenate([vertices, normals, uv], axis=1).astype("<f4")
    face = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    face["n"] = 3
    face["i"] = faces
    atomic_write_bytes(path, header + vert.tobytes() + face.tobytes())


def _sphere_template(nu: int = 20, nv: int = 10):
    th = np.linspace(0.0, np.pi, nv + 1)
    ph = np.linspace(0.0, 2.0 * np.pi, nu + 1)
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    uv = np.stack([PH / (2 * np.pi), TH / np.pi], -1).reshape(-1, 2)
    idx = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return n, uv, faces


def crown_mesh(layout: OrchardLayout, leaf_tile_m: float = 1.5):
    """All crown blobs as one triangle mesh (one Mitsuba shape: fast to trace).

    Each blob is an ellipsoid (radii rx, ry, rz); uv are scaled so that one leaf tile covers
    about ``leaf_tile_m`` metres of crown surface everywhere.
    """
    n, uv, faces = _sphere_template()
    V, N, U, F = [], [], [], []
    for tree in layout.trees:
        for cx, cy, cz, rx, ry, rz in tree.crown:
            radii = np.array([rx, ry, rz])
            V.append(np.array([cx, cy, cz]) + n * radii)
            normal = n / radii
            N.append(normal / np.linalg.norm(normal, axis=1, keepdims=True))
            r = radii.mean()
            U.append(uv * np.array([2 * np.pi * r / leaf_tile_m, np.pi * r / leaf_tile_m]))
            F.append(faces + sum(len(v) for v in V[:-1]))
    return np.concatenate(V), np.concatenate(N), np.concatenate(U), np.concatenate(F)


def trunk_mesh(layout: OrchardLayout, bark_tile_m: float = 0.8, segments: int = 14):
    """All trunks (and the board's post) as one mesh of open cylinders from the ground up."""
    ang = np.linspace(0.0, 2 * np.pi, segments + 1)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    cylinders = [(t.x, t.y, t.trunk_radius, t.trunk_height) for t in layout.trees]
    if layout.board is not None:
        b = layout.board
        cylinders.append((b.x, b.y + 0.05, 0.04, b.z - b.size / 2))
    V, N, U, F = [], [], [], []
    base = 0
    for x, y, r, h in cylinders:
        bottom = np.column_stack([x + r * ring[:, 0], y + r * ring[:, 1], np.zeros(len(ring))])
        top = bottom.copy()
        top[:, 2] = h
        V.append(np.concatenate([bottom, top]))
        normal = np.column_stack([ring, np.zeros(len(ring))])
        N.append(np.concatenate([normal, normal]))
        u = ang / (2 * np.pi) * max(1.0, round(2 * np.pi * r / (bark_tile_m / 2)))
        U.append(
            np.concatenate(
                [np.column_stack([u, np.zeros_like(u)]), np.column_stack([u, np.full_like(u, h / bark_tile_m)])]
            )
        )
        k = np.arange(segments)
        m = segments + 1
        F.append(base + np.concatenate([np.stack([k, k + 1, m + k], 1), np.stack([k + 1, m + k + 1, m + k], 1)]))
        base += 2 * m
    return np.concatenate(V), np.concatenate(N), np.concatenate(U), np.concatenate(F)


def layout_key(layout: OrchardLayout) -> str:
    import hashlib
    import json

    return hashlib.sha1(json.dumps(layout.to_dict(), sort_keys=True).encode()).hexdigest()[:12]


def mesh_files(layout: OrchardLayout, cache_dir: Path) -> dict:
    key = layout_key(layout)
    paths = {
        "crowns": Path(cache_dir) / "meshes" / f"crowns_{key}.ply",
        "trunks": Path(cache_dir) / "meshes" / f"trunks_{key}.ply",
    }
    if not any(t.crown for t in layout.trees):
        paths.pop("crowns")
    if not layout.trees and layout.board is None:
        paths.pop("trunks")
    if "crowns" in paths and not paths["crowns"].is_file():
        _write_ply(paths["crowns"], *crown_mesh(layout))
    if "trunks" in paths and not paths["trunks"].is_file():
        _write_ply(paths["trunks"], *trunk_mesh(layout))
    return paths


def scene_dict(
    layout: OrchardLayout,
    illumination: SunSky,
    cache_dir: Path,
    *,
    texture_seed: int | None = None,
    max_bounces: int = 3,
) -> dict:
    """The Mitsuba scene (no sensor: sensors are passed to `mi.render`).

    ``max_bounces``: the longest light path, Mitsuba's ``max_depth`` (2 = direct light only, 3 = one
    bounce of indirect light).

    Trees are two triangle meshes (all crowns, all trunks): Mitsuba's scalar AOV integrator
    slows down with the number of shapes, meshes keep it at a fraction of a second.
    """
    from hawkstereo.synth import require_mitsuba
    from hawkstereo.synth.textures import sky, texture_file

    mi = require_mitsuba()
    T = mi.ScalarTransform4f
    tseed = layout.seed if texture_seed is None else texture_seed
    cache_dir = Path(cache_dir)
    bark, leaves = texture_file("bark", tseed, cache_dir), texture_file("leaves", tseed, cache_dir)
    ground, board_tex = texture_file("ground", tseed, cache_dir), texture_file("board", tseed, cache_dir)
    meshes = mesh_files(layout, cache_dir)

    envmap = sky((illumination.sky_zenith, illumination.sky_horizon, (0.02, 0.02, 0.02)))
    d: dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": max_bounces},  # Mitsuba's name for the path length
        "sky": {"type": "envmap", "bitmap": mi.Bitmap(envmap), "to_world": T().rotate([1, 0, 0], 90)},
        "sun": {
            "type": "directional",
            "direction": (-illumination.sun_direction).tolist(),
            "irradiance": {"type": "rgb", "value": list(illumination.sun_irradiance)},
        },
        "ground": {
            "type": "rectangle",
            "to_world": T().scale([400.0, 400.0, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": _bitmap(ground, (200.0, 200.0))},
        },
    }
    if "trunks" in meshes:
        d["trunks"] = {
            "type": "ply",
            "filename": str(meshes["trunks"]),
            "face_normals": False,
            "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": _bitmap(bark)}},
        }
    if "crowns" in meshes:
        d["crowns"] = {
            "type": "ply",
            "filename": str(meshes["crowns"]),
            "face_normals": False,
            "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": _bitmap(leaves)}},
        }
    if layout.board is not None:
        b = layout.board
        half = b.size / 2
        d["board"] = {
            "type": "rectangle",
            "to_world": T().translate([b.x, b.y, b.z]).rotate([1, 0, 0], 90).scale([half, half, 1]),
            "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": _bitmap(board_tex)}},
        }
    return d


def load_scene(layout: OrchardLayout, illumination: SunSky, cache_dir: Path, **kwargs):
    """The loaded Mitsuba scene; ``kwargs`` go to `scene_dict` (``texture_seed``, ``max_bounces``)."""
    from hawkstereo.synth import require_mitsuba

    mi = require_mitsuba()
    return mi.load_dict(scene_dict(layout, illumination, cache_dir, **kwargs))
