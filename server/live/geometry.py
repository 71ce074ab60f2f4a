"""The scene's primitive geoms grouped into instanced batches that share one unit mesh each.

Every task scene is built from MuJoCo primitives (planes, boxes, spheres, ellipsoids, cylinders and
capsules). Each primitive kind becomes one *unit mesh* (a box of half-extent 1, a sphere and a
cylinder of radius 1 and half-height 1) drawn once per geom with a per-instance scale, colour and
pose, so a whole scene is a handful of instanced draws, and a frame's update is one position array
and one orientation array per batch. A capsule is drawn as a cylinder plus two spheres at its ends
(an instanced capsule cannot be scaled without squashing its caps).

Geoms on bodies welded to the world never move; they go in separate *static* batches that are sent
once and never updated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

PrimitiveKind = Literal["box", "sphere", "cylinder"]

#: Geom groups drawn (MuJoCo shows groups 0-2 by default; higher groups are collision-only).
VISIBLE_GROUPS = (0, 1, 2)


@dataclass(frozen=True)
class UnitMesh:
    """A unit primitive: vertices (V, 3) float32 in [m] and faces (F, 3) uint32."""

    vertices: np.ndarray
    faces: np.ndarray
    flat_shading: bool


def unit_box() -> UnitMesh:
    """The cube [-1, 1]^3, four vertices per face so each face shades flat."""
    corners = np.array(
        [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32
    )
    # Each face as 4 corner indices, counter-clockwise seen from outside.
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    vertices, faces = [], []
    for quad in quads:
        base = len(vertices)
        vertices.extend(corners[i] for i in quad)
        faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return UnitMesh(np.array(vertices, dtype=np.float32), np.array(faces, dtype=np.uint32), True)


def unit_sphere(subdivisions: int = 2) -> UnitMesh:
    """An icosphere of radius 1 (``subdivisions`` 2 gives 320 faces)."""
    t = (1.0 + 5.0**0.5) / 2.0
    vertices = [
        (-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
        (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1),
    ]  # fmt: skip
    faces = [
        (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
        (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
        (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
    ]  # fmt: skip
    verts = [np.asarray(v, dtype=float) / np.linalg.norm(v) for v in vertices]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def midpoint(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new_faces = []
        for a, b, c in faces:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new_faces
    return UnitMesh(np.array(verts, dtype=np.float32), np.array(faces, dtype=np.uint32), False)


def unit_cylinder(segments: int = 24) -> UnitMesh:
    """A cylinder of radius 1 along z from -1 to 1; the caps have their own rim vertices."""
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    vertices: list[np.ndarray] = []
    faces: list[tuple[int, int, int]] = []
    # Side: two rings.
    bottom = [np.array([x, y, -1.0]) for x, y in ring]
    top = [np.array([x, y, 1.0]) for x, y in ring]
    vertices += bottom + top
    for i in range(segments):
        j = (i + 1) % segments
        faces += [(i, j, segments + j), (i, segments + j, segments + i)]
    # Caps: a centre vertex and a separate rim each, so the side shading does not bleed in.
    for z, flip in ((1.0, False), (-1.0, True)):
        centre = len(vertices)
        vertices.append(np.array([0.0, 0.0, z]))
        rim = len(vertices)
        vertices += [np.array([x, y, z]) for x, y in ring]
        for i in range(segments):
            a, b = rim + i, rim + (i + 1) % segments
            faces.append((centre, b, a) if flip else (centre, a, b))
    return UnitMesh(np.array(vertices, dtype=np.float32), np.array(faces, dtype=np.uint32), False)


UNIT_MESHES = {"box": unit_box, "sphere": unit_sphere, "cylinder": unit_cylinder}


@dataclass
class GeomBatch:
    """Instances of one unit mesh, all static or all moving.

    Attributes:
        name: Scene-tree name of the batch (``/static/box``, ``/dynamic/cylinder``, ...).
        kind: The unit mesh.
        dynamic: Whether the instances move (their poses are streamed every frame).
        geom_ids: The MuJoCo geom of each instance, shape (N,).
        body_ids: The body each instance's geom belongs to, shape (N,).
        local_wxyzs: Each geom's orientation in its body's frame (w, x, y, z), shape (N, 4).
        offsets: Offset of each instance along its geom's local z axis in [m], shape (N,)
            (nonzero only for the end spheres of a capsule).
        scales: Per-axis scale of each instance in [m], shape (N, 3).
        colors: RGB of each instance, uint8, shape (N, 3).
        opacities: Opacity of each instance in [0, 1], shape (N,).
    """

    name: str
    kind: PrimitiveKind
    dynamic: bool
    geom_ids: np.ndarray
    body_ids: np.ndarray
    local_wxyzs: np.ndarray
    offsets: np.ndarray
    scales: np.ndarray
    colors: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return len(self.geom_ids)

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        """World positions of the instances in [m], shape (N, 3)."""
        positions = data.geom_xpos[self.geom_ids]
        if self.offsets.any():
            # Column 2 of each geom's rotation matrix is its local z axis in the world frame.
            z_axes = data.geom_xmat[self.geom_ids][:, 2::3]
            positions = positions + self.offsets[:, None] * z_axes
        return positions

    def wxyzs(self, data: mujoco.MjData) -> np.ndarray:
        """World orientations of the instances as unit quaternions (w, x, y, z), shape (N, 4)."""
        return quaternion_multiply(data.xquat[self.body_ids], self.local_wxyzs)


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a ⊗ b`` of quaternions (w, x, y, z), each (N, 4), vectorised."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    out = np.empty((len(a), 4))
    out[:, 0] = aw * bw - ax * bx - ay * by - az * bz
    out[:, 1] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 2] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


_PLANE_HALF_THICKNESS = 0.001  # [m] a plane is drawn as a thin box just below its surface


def scene_batches(model: mujoco.MjModel) -> list[GeomBatch]:
    """Group every visible geom of ``model`` into batches by (unit mesh, static or moving).

    Raises:
        ValueError: A geom is a mesh, height field or other non-primitive type.
    """
    entries: dict[tuple[PrimitiveKind, bool], list[tuple[int, float, np.ndarray, np.ndarray]]] = {}
    G = mujoco.mjtGeom
    for geom in range(model.ngeom):
        if model.geom_group[geom] not in VISIBLE_GROUPS:
            continue
        rgba = np.asarray(model.geom_rgba[geom], dtype=float)
        if rgba[3] <= 0.0:
            continue
        size = np.asarray(model.geom_size[geom], dtype=float)
        dynamic = bool(model.body_weldid[model.geom_bodyid[geom]] != 0)
        kind = int(model.geom_type[geom])

        def add(primitive: PrimitiveKind, offset: float, scale: np.ndarray) -> None:
            entries.setdefault((primitive, dynamic), []).append((geom, offset, scale, rgba))

        if kind == G.mjGEOM_BOX:
            add("box", 0.0, size)
        elif kind == G.mjGEOM_PLANE:
            # A plane's size is its half extent; 0 means infinite, drawn as 10 m.
            half_x = size[0] if size[0] > 0 else 10.0
            half_y = size[1] if size[1] > 0 else 10.0
            add("box", -_PLANE_HALF_THICKNESS, np.array([half_x, half_y, _PLANE_HALF_THICKNESS]))
        elif kind == G.mjGEOM_SPHERE:
            add("sphere", 0.0, np.full(3, size[0]))
        elif kind == G.mjGEOM_ELLIPSOID:
            add("sphere", 0.0, size.copy())
        elif kind == G.mjGEOM_CYLINDER:
            add("cylinder", 0.0, np.array([size[0], size[0], size[1]]))
        elif kind == G.mjGEOM_CAPSULE:
            radius, half_length = size[0], size[1]
            add("cylinder", 0.0, np.array([radius, radius, half_length]))
            add("sphere", half_length, np.full(3, radius))
            add("sphere", -half_length, np.full(3, radius))
        else:
            raise ValueError(
                f"geom {geom} ({model.geom(geom).name!r}) has type {G(kind).name}; the live view "
                "draws only plane, box, sphere, ellipsoid, cylinder and capsule geoms"
            )

    batches = []
    for (primitive, dynamic), rows in sorted(entries.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        batches.append(
            GeomBatch(
                name=f"/{'dynamic' if dynamic else 'static'}/{primitive}",
                kind=primitive,
                dynamic=dynamic,
                geom_ids=np.array([r[0] for r in rows], dtype=int),
                body_ids=np.array([model.geom_bodyid[r[0]] for r in rows], dtype=int),
                local_wxyzs=np.array([model.geom_quat[r[0]] for r in rows], dtype=float),
                offsets=np.array([r[1] for r in rows], dtype=float),
                scales=np.array([r[2] for r in rows], dtype=np.float32),
                colors=np.array([np.round(r[3][:3] * 255) for r in rows], dtype=np.uint8),
                opacities=np.array([r[3][3] for r in rows], dtype=np.float32),
            )
        )
    return batches
