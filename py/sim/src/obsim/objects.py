"""Object corpora: the built-in procedural corpus and LIBERO's ``stable_hope_objects``.

An :class:`ObjectSpec` holds what the simulator needs about one object, in
the object frame (z up, origin near the centre):

* ``collision``: the true hull the simulator grasps, a compound of primitives
  (boxes, cylinders) and convex meshes;
* ``visual``: a textured mesh used only for rendering (``contype = 0``);
* ``texture_png``: the texture image as PNG bytes.

The procedural corpus (:func:`procedural_corpus`, the default that needs no
download) has 13 objects: 6 whose hull is a single box at grocery-box sizes,
so that a fitted bounding box is exact, and 7 curved ones (cans, bottles with
necks, gable-top cartons) whose bounding box is wrong at the contacts. Each has
a distinct procedural texture drawn from a seeded RNG (seed = object index).

:func:`libero_corpus` reads LIBERO's layout: one folder per object with an
XML whose ``object`` body carries the group-0 collision geoms (the true hull)
and a group-1 mesh geom with the visual mesh (legacy ``.msh``) and its
texture. Missing or unreadable files raise :class:`AssetError` with the path.
The repository carries the 13 objects in ``assets/libero-hope``
(:data:`LIBERO_DIR`, relative to the repository root).

Placement (:func:`libero_placement_quat`): LIBERO does not drop a HOPE object
in its XML frame. Each object class of LIBERO's
``libero/libero/envs/objects/hope_objects.py`` names a ``rotation`` (an angle
range, or a dict of ranges per axis) and a ``rotation_axis``
(``HopeBaseObject``'s default ``(pi/2, pi/2)`` about ``x``); the table samplers
(``TableRegionSampler._sample_quat`` in
``libero/libero/envs/regions/workspace_region_sampler.py``) turn them into a
quaternion in robosuite's ``(x, y, z, w)`` order, and ``_reset_internal`` in
``libero/libero/envs/bddl_base_domain.py`` writes those four numbers unchanged
into the object's free joint, which MuJoCo reads as ``(w, x, y, z)``. The
orientation the objects rest in within LIBERO is therefore that of the four
numbers read as ``(w, x, y, z)``; it stands the bottles, cartons and cans up
(the XML ``y`` axis becomes vertical, except for BBQ sauce, upright in its XML
frame) and lays the flat boxes on their largest face. :func:`load_libero_object`
applies that rotation to every collision and visual geom, so the
:class:`ObjectSpec` is already in the placed frame (object-frame ``z`` is
LIBERO's up) and the scene's random yaw and tilt come on top of it.

Single box / curved (:data:`LIBERO_SINGLE_BOX`): the paper's split, an explicit
list, not derived from the hull: single box = butter, cookies, cream cheese,
chocolate pudding, popcorn, BBQ sauce; curved = alphabet soup, ketchup,
macaroni and cheese, milk, orange juice, salad dressing, tomato sauce. (The
hull does not decide it: BBQ sauce's hull is 3 boxes, macaroni and cheese's is
one.) An object outside the 13 counts as a single box when its hull is one box.

Material (:data:`MATERIALS`, :data:`LIBERO_MATERIAL`): the surface the gripper
touches, which sets the median of the object's friction prior
(``scene.material_friction`` of the generator config, :mod:`obsim.physics`):
``cardboard`` (dry-goods boxes), ``carton`` (coated drink cartons),
``plastic`` (bottles), ``metal`` (cans). Procedural objects name theirs in
code; an object outside the 13 LIBERO-HOPE objects is ``cardboard``.
"""

from __future__ import annotations

import struct
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

LIBERO_DIR = Path("assets") / "libero-hope"
"""The in-repository LIBERO-HOPE assets, relative to the repository root."""

LIBERO_SINGLE_BOX = frozenset(
    {"butter", "cookies", "cream_cheese", "chocolate_pudding", "popcorn", "bbq_sauce"}
)
"""The paper's single-box LIBERO objects; the other 7 of the 13 are curved."""

LIBERO_CURVED = frozenset(
    {
        "alphabet_soup", "ketchup", "macaroni_and_cheese", "milk", "orange_juice", "salad_dressing",
        "tomato_sauce",
    }
)  # fmt: skip
"""The paper's curved LIBERO objects."""

MATERIALS = ("cardboard", "carton", "plastic", "metal")
"""The contact materials of the corpora (module docstring)."""

LIBERO_MATERIAL = {
    "alphabet_soup": "metal", "tomato_sauce": "metal",
    "bbq_sauce": "plastic", "ketchup": "plastic", "salad_dressing": "plastic",
    "milk": "carton", "orange_juice": "carton",
    "butter": "cardboard", "chocolate_pudding": "cardboard", "cookies": "cardboard",
    "cream_cheese": "cardboard", "macaroni_and_cheese": "cardboard", "popcorn": "cardboard",
}  # fmt: skip
"""The contact material of each LIBERO-HOPE object (what its package is made of)."""

_HALF_PI = float(np.pi / 2)

LIBERO_ROTATION: dict[str, tuple[tuple[str, float], ...]] = {
    "alphabet_soup": (("z", _HALF_PI),),
    "bbq_sauce": (("x", _HALF_PI),),
    "butter": (("x", 0.0),),
    "chocolate_pudding": (("x", 0.0),),
    "cookies": (("x", _HALF_PI),),
    "cream_cheese": (("x", 0.0),),
    "ketchup": (("x", _HALF_PI), ("z", _HALF_PI)),
    "macaroni_and_cheese": (("x", _HALF_PI), ("z", _HALF_PI)),
    "milk": (("x", _HALF_PI), ("z", _HALF_PI)),
    "orange_juice": (("x", _HALF_PI), ("z", _HALF_PI)),
    "popcorn": (("x", 0.0),),
    "salad_dressing": (("x", _HALF_PI), ("z", _HALF_PI)),
    "tomato_sauce": (("z", _HALF_PI),),
}
"""Per object, LIBERO's placement rotation (``hope_objects.py``): ``(axis, angle)`` in the
order LIBERO composes them (every range there is a single angle). An object not listed gets
``HopeBaseObject``'s default, ``pi/2`` about ``x``."""

_LIBERO_DEFAULT_ROTATION: tuple[tuple[str, float], ...] = (("x", _HALF_PI),)


class CorpusError(ValueError):
    """The ``--corpus`` argument names no known corpus."""


class AssetError(ValueError):
    """An object asset is missing, unreadable or malformed; the message names the file."""


@dataclass(frozen=True)
class CollisionGeom:
    """One collision primitive of the true hull, in the object frame."""

    kind: str
    """``box`` (size = half-extents), ``cylinder`` (size = radius, half-height) or ``mesh``.

    A ``mesh`` is the convex hull of ``vertices``."""
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    """Unit quaternion (w, x, y, z), object from geom."""
    vertices: FloatArray | None = None


@dataclass
class ObjectSpec:
    """One object of a corpus (see the module docstring)."""

    name: str
    single_box: bool
    collision: list[CollisionGeom]
    texture_png: bytes
    material: str
    """Contact material, one of :data:`MATERIALS` (the median of its friction prior)."""
    visual_vertices: FloatArray | None = None
    visual_faces: npt.NDArray[np.int64] | None = None
    visual_texcoords: FloatArray | None = None
    visual_msh: bytes | None = None
    visual_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    visual_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    visual_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    source: str = "procedural"
    _hull: FloatArray | None = field(default=None, repr=False)

    def hull_points(self) -> FloatArray:
        """Points on the true hull (object frame): box corners, cylinder rims (64 per rim), mesh vertices."""
        if self._hull is None:
            self._hull = np.concatenate([_geom_points(g) for g in self.collision])
        return self._hull

    def half_extents(self) -> FloatArray:
        """Half-extents of the axis-aligned box of the hull in the object frame."""
        p = self.hull_points()
        return np.asarray(0.5 * (p.max(axis=0) - p.min(axis=0)), dtype=np.float64)

    def centre(self) -> FloatArray:
        """Centre of the axis-aligned box of the hull in the object frame."""
        p = self.hull_points()
        return np.asarray(0.5 * (p.max(axis=0) + p.min(axis=0)), dtype=np.float64)


def quat_to_matrix(q: tuple[float, float, float, float] | FloatArray) -> FloatArray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(a: tuple[float, ...] | FloatArray, b: tuple[float, ...] | FloatArray) -> FloatArray:
    """Hamilton product ``a b`` of quaternions in (w, x, y, z) order (rotation ``b`` first)."""
    w1, x1, y1, z1 = (float(v) for v in a)
    w0, x0, y0, z0 = (float(v) for v in b)
    return np.array(
        [
            w1 * w0 - x1 * x0 - y1 * y0 - z1 * z0,
            w1 * x0 + x1 * w0 + y1 * z0 - z1 * y0,
            w1 * y0 - x1 * z0 + y1 * w0 + z1 * x0,
            w1 * z0 + x1 * y0 - y1 * x0 + z1 * w0,
        ]
    )


def libero_placement_quat(name: str) -> tuple[float, float, float, float]:
    """The (w, x, y, z) orientation LIBERO gives object ``name`` on the table (module docstring).

    Composes :data:`LIBERO_ROTATION`'s axis rotations as robosuite quaternions in (x, y, z, w)
    order, later ones on the left, then reads the four numbers as (w, x, y, z), as MuJoCo does
    with the free-joint ``qpos`` that LIBERO writes them into.
    """
    xyzw = np.array([0.0, 0.0, 0.0, 1.0])
    for axis, angle in LIBERO_ROTATION.get(name, _LIBERO_DEFAULT_ROTATION):
        step = np.zeros(4)
        step["xyz".index(axis)] = np.sin(angle / 2)
        step[3] = np.cos(angle / 2)
        # Hamilton product in (x, y, z, w) order, as robosuite's quat_multiply(step, xyzw)
        w_then = quat_multiply(np.roll(step, 1), np.roll(xyzw, 1))
        xyzw = np.roll(w_then, -1)
    q = xyzw / np.linalg.norm(xyzw)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _geom_points(g: CollisionGeom) -> FloatArray:
    if g.kind == "box":
        e = np.asarray(g.size, dtype=np.float64)
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
        )
        local = signs * e
    elif g.kind == "cylinder":
        r, h = g.size
        ang = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
        local = np.concatenate(
            [np.column_stack([ring, np.full(64, -h)]), np.column_stack([ring, np.full(64, h)])]
        )
    elif g.kind == "mesh":
        assert g.vertices is not None
        local = np.asarray(g.vertices, dtype=np.float64)
    else:
        raise AssetError(f"unsupported collision geom type '{g.kind}'")
    out: FloatArray = local @ quat_to_matrix(g.quat).T + np.asarray(g.pos)
    return out


# ---------------------------------------------------------------------------
# PNG encoding (deterministic, no dependency) and procedural textures


def encode_png(image: npt.NDArray[np.uint8]) -> bytes:
    """Encodes an (H, W, 3) uint8 image as a PNG (deterministic bytes)."""
    h, w, _ = image.shape
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
        )

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 9))
        + chunk(b"IEND", b"")
    )


def _hsv(h: float, s: float, v: float) -> FloatArray:
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def procedural_texture(index: int, size: int = 128) -> npt.NDArray[np.uint8]:
    """A distinct texture per object index: seeded colours and one of four patterns plus a label band."""
    rng = np.random.default_rng(1000 + index)
    hue = (index * 0.61803398875) % 1.0
    base = _hsv(hue, 0.55 + 0.3 * rng.random(), 0.55 + 0.35 * rng.random())
    accent = _hsv((hue + 0.5) % 1.0, 0.7, 0.9)
    v, u = np.mgrid[0:size, 0:size] / size
    pattern = index % 4
    freq = 3 + index % 5
    if pattern == 0:
        mask = (np.floor(u * freq * 2) + np.floor(v * freq * 2)) % 2 == 0
    elif pattern == 1:
        mask = np.sin(2 * np.pi * freq * (u + 0.3 * v)) > 0.3
    elif pattern == 2:
        cx, cy = (u * freq) % 1 - 0.5, (v * freq) % 1 - 0.5
        mask = cx**2 + cy**2 < 0.09
    else:
        mask = np.sin(2 * np.pi * freq * v) * np.sin(2 * np.pi * (freq + 2) * u) > 0.2
    img = np.where(mask[..., None], accent, base)
    band = (v > 0.4 + 0.02 * (index % 5)) & (v < 0.55 + 0.02 * (index % 5))
    img = np.where(band[..., None], np.array([0.95, 0.95, 0.92]), img)
    img = img * (0.9 + 0.1 * rng.random((size, size, 1)))
    return np.asarray(np.clip(img * 255, 0, 255), dtype=np.uint8)


# ---------------------------------------------------------------------------
# visual meshes of the procedural objects


def _outward(verts: FloatArray, faces: list[list[int]]) -> list[list[int]]:
    """Orders each triangle of a convex part counter-clockwise seen from outside."""
    centre = verts.mean(axis=0)
    out = []
    for f in faces:
        a, b, c = verts[f[0]], verts[f[1]], verts[f[2]]
        n = np.cross(b - a, c - a)
        out.append(f if np.dot(n, (a + b + c) / 3 - centre) >= 0 else [f[0], f[2], f[1]])
    return out


def _box_mesh(e: FloatArray) -> tuple[FloatArray, list[list[int]], FloatArray]:
    verts: list[list[float]] = []
    uvs: list[list[float]] = []
    faces: list[list[int]] = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a, b = [k for k in range(3) if k != axis]
            base = len(verts)
            for ca, cb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = [0.0, 0.0, 0.0]
                p[axis], p[a], p[b] = sign * e[axis], ca * e[a], cb * e[b]
                verts.append(p)
                uvs.append([(ca + 1) / 2, (cb + 1) / 2])
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.array(verts), _outward(np.array(verts), faces), np.array(uvs)


def _cylinder_mesh(r: float, h: float, n: int = 32) -> tuple[FloatArray, list[list[int]], FloatArray]:
    verts: list[list[float]] = []
    uvs: list[list[float]] = []
    faces: list[list[int]] = []
    for i in range(n + 1):
        a = 2 * np.pi * i / n
        verts += [[r * np.cos(a), r * np.sin(a), -h], [r * np.cos(a), r * np.sin(a), h]]
        uvs += [[i / n, 0.0], [i / n, 1.0]]
    for i in range(n):
        k = 2 * i
        faces += [[k, k + 2, k + 3], [k, k + 3, k + 1]]
    for z in (-h, h):
        c = len(verts)
        verts.append([0.0, 0.0, z])
        uvs.append([0.5, 0.5])
        for i in range(n):
            a = 2 * np.pi * i / n
            verts.append([r * np.cos(a), r * np.sin(a), z])
            uvs.append([0.5 + 0.5 * np.cos(a), 0.5 + 0.5 * np.sin(a)])
        for i in range(n):
            j = (i + 1) % n
            faces.append([c, c + 1 + i, c + 1 + j])
    return np.array(verts), _outward(np.array(verts), faces), np.array(uvs)


def _hull_mesh(points: FloatArray) -> tuple[FloatArray, list[list[int]], FloatArray]:
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    verts: list[list[float]] = []
    uvs: list[list[float]] = []
    faces: list[list[int]] = []
    centre = points.mean(axis=0)
    for simplex, eq in zip(hull.simplices, hull.equations, strict=True):
        tri = points[simplex]
        normal = eq[:3]
        if np.dot(np.cross(tri[1] - tri[0], tri[2] - tri[0]), normal) < 0:
            tri = tri[[0, 2, 1]]
        base = len(verts)
        for p in tri:
            d = p - centre
            verts.append(list(p))
            uvs.append(
                [0.5 + np.arctan2(d[1], d[0]) / (2 * np.pi), 0.5 + d[2] / (4 * np.abs(d).max() + 1e-9)]
            )
        faces.append([base, base + 1, base + 2])
    return np.array(verts), faces, np.array(uvs)


def _visual_from_collision(
    geoms: list[CollisionGeom],
) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray]:
    all_v: list[FloatArray] = []
    all_f: list[npt.NDArray[np.int64]] = []
    all_uv: list[FloatArray] = []
    offset = 0
    for g in geoms:
        if g.kind == "box":
            v, f, uv = _box_mesh(np.asarray(g.size))
        elif g.kind == "cylinder":
            v, f, uv = _cylinder_mesh(g.size[0], g.size[1])
        else:
            assert g.vertices is not None
            v, f, uv = _hull_mesh(np.asarray(g.vertices))
        v = v @ quat_to_matrix(g.quat).T + np.asarray(g.pos)
        all_v.append(v)
        all_f.append(np.asarray(f, dtype=np.int64) + offset)
        all_uv.append(uv)
        offset += len(v)
    return np.concatenate(all_v), np.concatenate(all_f), np.concatenate(all_uv)


def _gable_prism(hx: float, hy: float, z0: float, height: float) -> FloatArray:
    """Vertices of a gable roof: a triangular prism on a rectangle at z0 (ridge along y)."""
    return np.array(
        [
            [-hx, -hy, z0],
            [hx, -hy, z0],
            [-hx, hy, z0],
            [hx, hy, z0],
            [0.0, -hy, z0 + height],
            [0.0, hy, z0 + height],
        ]
    )


_PROCEDURAL_MATERIAL = {
    "tea_box": "cardboard", "butter_box": "cardboard", "cracker_box": "cardboard",
    "pudding_box": "cardboard", "soap_box": "cardboard", "juice_box": "carton",
    "soup_can": "metal", "soda_can": "metal", "tuna_can": "metal",
    "water_bottle": "plastic", "ketchup_bottle": "plastic",
    "milk_carton": "carton", "juice_carton": "carton",
}  # fmt: skip
"""The contact material of each procedural object."""


def _procedural_geoms() -> list[tuple[str, bool, list[CollisionGeom]]]:
    boxes = [
        ("tea_box", (0.035, 0.022, 0.045)),
        ("butter_box", (0.045, 0.018, 0.015)),
        ("cracker_box", (0.060, 0.025, 0.080)),
        ("pudding_box", (0.040, 0.014, 0.028)),
        ("soap_box", (0.035, 0.025, 0.018)),
        ("juice_box", (0.028, 0.020, 0.055)),
    ]
    out: list[tuple[str, bool, list[CollisionGeom]]] = [
        (name, True, [CollisionGeom("box", e)]) for name, e in boxes
    ]
    out.append(("soup_can", False, [CollisionGeom("cylinder", (0.033, 0.050))]))
    out.append(("soda_can", False, [CollisionGeom("cylinder", (0.031, 0.061))]))
    out.append(("tuna_can", False, [CollisionGeom("cylinder", (0.037, 0.018))]))
    out.append(
        (
            "water_bottle",
            False,
            [
                CollisionGeom("cylinder", (0.030, 0.060), pos=(0.0, 0.0, -0.020)),
                CollisionGeom("cylinder", (0.021, 0.012), pos=(0.0, 0.0, 0.050)),
                CollisionGeom("cylinder", (0.012, 0.018), pos=(0.0, 0.0, 0.075)),
                CollisionGeom("cylinder", (0.015, 0.008), pos=(0.0, 0.0, 0.098)),
            ],
        )
    )
    out.append(
        (
            "ketchup_bottle",
            False,
            [
                CollisionGeom("cylinder", (0.028, 0.048), pos=(0.0, 0.0, -0.015)),
                CollisionGeom("cylinder", (0.011, 0.016), pos=(0.0, 0.0, 0.049)),
                CollisionGeom("cylinder", (0.016, 0.010), pos=(0.0, 0.0, 0.072)),
            ],
        )
    )
    for name, hx, hz, roof in (("milk_carton", 0.034, 0.065, 0.025), ("juice_carton", 0.029, 0.050, 0.020)):
        out.append(
            (
                name,
                False,
                [
                    CollisionGeom("box", (hx, hx, hz)),
                    CollisionGeom("mesh", (), vertices=_gable_prism(hx, hx, hz - 1e-4, roof)),
                ],
            )
        )
    return out


def procedural_corpus() -> list[ObjectSpec]:
    """The 13 built-in objects (indices 0-5 single boxes, 6-12 curved), generated by code."""
    specs = []
    for index, (name, single, geoms) in enumerate(_procedural_geoms()):
        v, f, uv = _visual_from_collision(geoms)
        specs.append(
            ObjectSpec(
                name=name,
                single_box=single,
                collision=geoms,
                texture_png=encode_png(procedural_texture(index)),
                material=_PROCEDURAL_MATERIAL[name],
                visual_vertices=v,
                visual_faces=f,
                visual_texcoords=uv,
            )
        )
    return specs


# ---------------------------------------------------------------------------
# LIBERO stable_hope_objects


def _floats(path: Path, el: ET.Element, attr: str, n: int, default: tuple[float, ...]) -> tuple[float, ...]:
    text = el.get(attr)
    if text is None:
        return default
    try:
        vals = tuple(float(t) for t in text.split())
    except ValueError:
        raise AssetError(f"{path}: attribute {attr}='{text}' is not a list of numbers") from None
    if len(vals) != n:
        raise AssetError(f"{path}: attribute {attr}='{text}' needs {n} numbers")
    return vals


def _unit_quat(path: Path, q: tuple[float, ...]) -> tuple[float, float, float, float]:
    norm = float(np.linalg.norm(q))
    if not norm > 1e-12:
        raise AssetError(f"{path}: zero quaternion {q}")
    w, x, y, z = (v / norm for v in q)
    return (w, x, y, z)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise AssetError(f"missing asset file: {path}") from None
    except OSError as e:
        raise AssetError(f"cannot read asset file {path}: {e}") from None


def load_libero_object(xml_path: Path) -> ObjectSpec:
    """Reads one LIBERO object XML (see the module docstring for what is kept).

    Quirks handled: quaternions that are not unit length (normalised, as
    MuJoCo does), commented-out mesh paths (ignored), geoms without a group
    attribute (group 0, MuJoCo's default), texture and material names shared
    between objects (renamed when the scene is built).

    Every collision geom and the visual geom are rotated by
    :func:`libero_placement_quat` of the folder's name about the XML frame's
    origin, so that the returned spec (hull points, geom poses, half-extents,
    centre) is in LIBERO's placed frame, z up.
    """
    data = _read_bytes(xml_path)
    name = xml_path.parent.name
    place = libero_placement_quat(name)
    place_rot = quat_to_matrix(place)

    def placed(
        pos: tuple[float, ...], quat: tuple[float, float, float, float]
    ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        p = place_rot @ np.asarray(pos, dtype=np.float64)
        q = quat_multiply(place, quat)
        q = q / np.linalg.norm(q)
        return (float(p[0]), float(p[1]), float(p[2])), (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise AssetError(f"{xml_path}: unreadable XML: {e}") from None
    base = xml_path.parent
    meshes = {m.get("name"): m for m in root.iter("mesh")}
    textures = {t.get("name"): t for t in root.iter("texture")}
    materials = {m.get("name"): m for m in root.iter("material")}
    body = next((b for b in root.iter("body") if b.get("name") == "object"), None)
    if body is None:
        raise AssetError(f"{xml_path}: no body named 'object'")
    collision: list[CollisionGeom] = []
    visual: ET.Element | None = None
    for g in body.iter("geom"):
        group = g.get("group", "0")
        kind = g.get("type", "sphere")
        pos = _floats(xml_path, g, "pos", 3, (0.0, 0.0, 0.0))
        quat = _unit_quat(xml_path, _floats(xml_path, g, "quat", 4, (1.0, 0.0, 0.0, 0.0)))
        if group == "0" and g.get("contype", "1") != "0":
            if kind == "box":
                size = _floats(xml_path, g, "size", 3, ())
            elif kind == "cylinder":
                size = _floats(xml_path, g, "size", 2, ())
            else:
                raise AssetError(f"{xml_path}: unsupported collision geom type '{kind}'")
            if min(size) <= 0:
                raise AssetError(f"{xml_path}: non-positive geom size {size}")
            collision.append(CollisionGeom(kind, size, *placed(pos, quat)))
        elif group == "1" and kind == "mesh" and visual is None:
            visual = g
    if not collision:
        raise AssetError(f"{xml_path}: the object body has no group-0 collision geoms")
    if visual is None:
        raise AssetError(f"{xml_path}: the object body has no group-1 visual mesh geom")
    mesh_el = meshes.get(visual.get("mesh"))
    if mesh_el is None or mesh_el.get("file") is None:
        raise AssetError(f"{xml_path}: visual mesh '{visual.get('mesh')}' has no <mesh file=...> asset")
    msh_path = base / str(mesh_el.get("file"))
    msh = _read_bytes(msh_path)
    if len(msh) < 16:
        raise AssetError(f"{msh_path}: truncated .msh file ({len(msh)} bytes)")
    nv, nn, nt, nf = struct.unpack("<4i", msh[:16])
    expected = 16 + 4 * (3 * nv + 3 * nn + 2 * nt + 3 * nf)
    if min(nv, nn, nt, nf) < 0 or len(msh) != expected:
        raise AssetError(f"{msh_path}: malformed .msh file (header {nv},{nn},{nt},{nf}; {len(msh)} bytes)")
    scale = _floats(msh_path, mesh_el, "scale", 3, (1.0, 1.0, 1.0))
    material = materials.get(visual.get("material"))
    tex_el = textures.get(material.get("texture")) if material is not None else None
    if tex_el is None or tex_el.get("file") is None:
        raise AssetError(f"{xml_path}: visual geom has no textured material")
    png = _read_bytes(base / str(tex_el.get("file")))
    if not png.startswith(b"\x89PNG"):
        raise AssetError(f"{base / str(tex_el.get('file'))}: not a PNG file")
    vpos = _floats(xml_path, visual, "pos", 3, (0.0, 0.0, 0.0))
    vquat = _unit_quat(xml_path, _floats(xml_path, visual, "quat", 4, (1.0, 0.0, 0.0, 0.0)))
    visual_pos, visual_quat = placed(vpos, vquat)
    if name in LIBERO_SINGLE_BOX or name in LIBERO_CURVED:
        single_box = name in LIBERO_SINGLE_BOX
    else:
        single_box = len(collision) == 1 and collision[0].kind == "box"
    return ObjectSpec(
        name=name,
        single_box=single_box,
        collision=collision,
        texture_png=png,
        material=LIBERO_MATERIAL.get(name, "cardboard"),
        visual_msh=msh,
        visual_scale=(scale[0], scale[1], scale[2]),
        visual_pos=visual_pos,
        visual_quat=visual_quat,
        source=str(xml_path),
    )


def libero_corpus(directory: str | Path) -> list[ObjectSpec]:
    """Reads every object folder ``DIR/<name>/<name>.xml`` (sorted by name).

    Raises :class:`AssetError` when the folder is missing, holds no object, or
    any object's files are missing or unreadable.
    """
    root = Path(directory)
    if not root.is_dir():
        raise AssetError(f"LIBERO asset folder not found: {root}")
    folders = sorted(p for p in root.iterdir() if p.is_dir())
    if not folders:
        raise AssetError(f"LIBERO asset folder {root} holds no object folders")
    specs = []
    for folder in folders:
        xml_path = folder / f"{folder.name}.xml"
        if not xml_path.is_file():
            raise AssetError(f"missing asset file: {xml_path}")
        specs.append(load_libero_object(xml_path))
    return specs


def load_corpus(spec: str) -> list[ObjectSpec]:
    """Resolves a ``--corpus`` argument: ``procedural`` or ``libero:DIR``."""
    if spec == "procedural":
        return procedural_corpus()
    if spec.startswith("libero:"):
        directory = spec[len("libero:") :]
        if not directory:
            raise CorpusError("corpus 'libero:' needs a folder: libero:DIR")
        return libero_corpus(directory)
    raise CorpusError(f"unknown corpus '{spec}' (expected 'procedural' or 'libero:DIR')")
