"""Exact gravity of a homogeneous polyhedron (Werner & Scheeres 1997) and mascon fillings.

The oracle: for a closed triangle mesh with outward (counter-clockwise seen from outside)
faces, density rho and gravitational constant G (only their product ``G rho`` enters),

    U(r)  =  G rho / 2 * sum_e L_e  r_e . E_e . r_e  -  G rho / 2 * sum_f w_f  r_f . F_f . r_f
    g(r)  = -G rho     * sum_e L_e  E_e . r_e       +  G rho     * sum_f w_f  F_f . r_f

with the sign convention U > 0 and g = grad U (Werner & Scheeres 1997, Celest. Mech. 65,
313, eqs. 12, 15). ``r_e`` and ``r_f`` run from the field point to any point of edge e /
face f, ``F_f = n_f n_f^T`` (the face's outward unit normal), ``E_e = n_A n_eA^T + n_B
n_eB^T`` (the two faces sharing the edge and the edge's outward in-plane normals in each),
``L_e = ln((a + b + e) / (a + b - e))`` (a, b: distances to the edge's ends, e its length)
and ``w_f`` the signed solid angle of the face seen from the field point. The Laplacian is
``-G rho sum_f w_f``: ``-4 pi G rho`` inside, 0 outside (``sum_f w_f`` is the winding
number times 4 pi, which also tests whether a point is inside).

The edge sum is evaluated face by face: each face contributes ``L_e (r_e . n_f)(n_ef .
r_e)`` for each of its three edges, which sums to the edge dyads since every edge belongs
to exactly two faces. Everything is vectorised over field points (processed in chunks so
that memory stays bounded). Pure numpy, no I/O except :func:`load_mesh`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Mesh", "load_mesh", "potential", "acceleration", "field", "solid_angle_sum", "inside",
           "mascon_grid", "mascon_field", "surface_distance", "volume_properties"]


@dataclass(frozen=True)
class Mesh:
    """A closed triangle mesh: ``vertices`` (V, 3) and zero-based ``triangles`` (F, 3), outward."""

    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def corners(self) -> np.ndarray:
        """(F, 3, 3): the three corner positions of each face."""
        return self.vertices[self.triangles]

    @property
    def normals(self) -> np.ndarray:
        """(F, 3) outward unit normals."""
        c = self.corners
        n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def load_mesh(vertices_csv: str | Path, triangles_csv: str | Path) -> Mesh:
    """Read a mesh from two CSV files with a header row (x, y, z) and (i, j, k)."""
    from ..atomic import note_input

    note_input(vertices_csv, "a mesh's vertices file")
    note_input(triangles_csv, "a mesh's triangles file")
    for path in (vertices_csv, triangles_csv):
        if not Path(path).is_file():  # /dev/zero or a FIFO would be read forever
            raise ValueError(f"{path} is not a regular file")
    v = np.loadtxt(vertices_csv, delimiter=",", skiprows=1, dtype=np.float64)
    t = np.loadtxt(triangles_csv, delimiter=",", skiprows=1, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"a mesh needs (V, 3) vertices and (F, 3) triangles, got {v.shape} and {t.shape}")
    if t.min() < 0 or t.max() >= len(v):
        raise ValueError(f"triangle indices must lie in [0, {len(v) - 1}], got [{t.min()}, {t.max()}]")
    mesh = Mesh(v, t)
    check_closed_outward(mesh)
    return mesh


def check_closed_outward(mesh: Mesh) -> None:
    """A ValueError unless the mesh is closed and wound outward, as the polyhedron's field and
    the signed distance assume: every edge shared by exactly two triangles that run it in
    opposite directions, and a positive volume. An open mesh or one wound inward gave a field
    and distances of the wrong sign with no word (a review's inverted tetrahedron: +0.577 at its
    centre for the true -0.577)."""
    t = mesh.triangles
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    n = int(t.max()) + 1
    key = directed[:, 0] * n + directed[:, 1]
    uniq, count = np.unique(key, return_counts=True)
    twice = uniq[count > 1]
    if twice.size:
        a, b = divmod(int(twice[0]), n)
        raise ValueError(f"the edge {a} -> {b} is run in the same direction by {int(count[count > 1][0])} triangles: "
                         "the mesh is not consistently wound (or not a closed 2-manifold)")
    reverse = directed[:, 1] * n + directed[:, 0]
    lone = ~np.isin(reverse, uniq)
    if lone.any():
        a, b = directed[int(np.argmax(lone))]
        raise ValueError(f"the edge {a} -> {b} has no triangle on its other side ({int(lone.sum())} such edges): the "
                         "mesh is not closed")
    V = volume_properties(mesh)[0]
    if not V > 0:
        raise ValueError(f"the mesh's signed volume is {V:.6g}: its triangles are wound inward; reverse each "
                         "triangle's vertex order (i, k, j)")


def volume_properties(mesh: Mesh) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume, centroid (3,) and the inertia tensor per unit density (3, 3) about the centroid,
    exactly, by signed tetrahedra from the origin."""
    a, b, c = (mesh.corners[:, i] for i in range(3))
    vol6 = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6 x signed volume of each tetrahedron
    V = vol6.sum() / 6.0
    centroid = (vol6[:, None] * (a + b + c)).sum(axis=0) / 24.0 / V
    # second moments int x_i x_j dV of a tetrahedron (0, a, b, c): vol/20 (sum of outer products + (a+b+c)(a+b+c)^T)
    s = a + b + c
    P = np.einsum("f,fi,fj->ij", vol6 / 6.0, s, s) + sum(np.einsum("f,fi,fj->ij", vol6 / 6.0, p, p) for p in (a, b, c))
    P /= 20.0
    P -= V * np.outer(centroid, centroid)  # about the centroid
    inertia = np.trace(P) * np.eye(3) - P
    return float(V), centroid, inertia


def _chunks(points: np.ndarray, n_faces: int, budget: int = 4_000_000):
    step = max(1, budget // max(1, 3 * n_faces))
    for i in range(0, len(points), step):
        yield slice(i, i + step)


def _terms(mesh: Mesh, p: np.ndarray):
    """Per field point (N, 3): (edge vector sum (N, 3), edge scalar sum (N,), face vector sum
    (N, 3), face scalar sum (N,), solid-angle sum (N,)), before the factor G rho."""
    c = mesh.corners  # (F, 3, 3)
    n = mesh.normals  # (F, 3)
    r = c[None, :, :, :] - p[:, None, None, :]  # (N, F, 3, 3): field point -> corners
    d = np.linalg.norm(r, axis=-1)  # (N, F, 3)
    # solid angle (Van Oosterom & Strackee): tan(w/2) = r1.(r2 x r3) / (d1 d2 d3 + d1 r2.r3 + d2 r3.r1 + d3 r1.r2)
    r1, r2, r3 = r[:, :, 0], r[:, :, 1], r[:, :, 2]
    d1, d2, d3 = d[:, :, 0], d[:, :, 1], d[:, :, 2]
    num = np.einsum("nfi,nfi->nf", r1, np.cross(r2, r3))
    den = d1 * d2 * d3 + d1 * np.einsum("nfi,nfi->nf", r2, r3) + d2 * np.einsum("nfi,nfi->nf", r3, r1) \
        + d3 * np.einsum("nfi,nfi->nf", r1, r2)
    w = 2.0 * np.arctan2(num, den)  # (N, F)
    rf_n = np.einsum("nfi,fi->nf", r1, n)  # r_f . n_f
    face_vec = np.einsum("nf,fi->ni", w * rf_n, n)
    face_sca = np.einsum("nf,nf->n", w, rf_n * rf_n)
    # edges i -> i+1 of each face; in-plane outward edge normals (edge x n, normalised)
    edge = np.roll(c, -1, axis=1) - c  # (F, 3, 3)
    elen = np.linalg.norm(edge, axis=-1)  # (F, 3)
    ne = np.cross(edge, n[:, None, :])
    ne /= np.linalg.norm(ne, axis=-1, keepdims=True)
    a, b = d, np.roll(d, -1, axis=2)  # (N, F, 3): distances to the edge's two ends
    L = np.log((a + b + elen) / (a + b - elen))
    re_n = np.einsum("nfki,fi->nfk", r, n)  # r_e . n_f (r_e: to the edge's first corner)
    re_ne = np.einsum("nfki,fki->nfk", r, ne)  # r_e . n_ef
    edge_vec = np.einsum("nfk,fi->ni", L * re_ne, n)
    edge_sca = np.einsum("nfk,nfk->n", L * re_ne, re_n)
    return edge_vec, edge_sca, face_vec, face_sca, w.sum(axis=1)


def field(mesh: Mesh, points, G_rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Potential (N,), acceleration (N, 3) and Laplacian (N,) at ``points`` (N, 3) or (3,).

    Sign convention: U > 0, g = grad U (the point-mass limit is U = GM/r)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    U = np.empty(len(p))
    g = np.empty((len(p), 3))
    lap = np.empty(len(p))
    for s in _chunks(p, len(mesh.triangles)):
        ev, es, fv, fs, ws = _terms(mesh, p[s])
        # r_e, r_f run from the field point to the body: the paper's r_e is body - point as well
        U[s] = 0.5 * G_rho * (es - fs)
        g[s] = -G_rho * (ev - fv)
        lap[s] = -G_rho * ws
    return U, g, lap


def potential(mesh: Mesh, points, G_rho: float) -> np.ndarray:
    """U(points) (N,), U > 0; see :func:`field`."""
    return field(mesh, points, G_rho)[0]


def acceleration(mesh: Mesh, points, G_rho: float) -> np.ndarray:
    """g = grad U at points, (N, 3); see :func:`field`."""
    return field(mesh, points, G_rho)[1]


def solid_angle_sum(mesh: Mesh, points) -> np.ndarray:
    """Sum of the faces' signed solid angles seen from each point (N,): 4 pi inside, 0 outside."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    out = np.empty(len(p))
    c = mesh.corners
    for s in _chunks(p, len(mesh.triangles)):
        r = c[None] - p[s, None, None, :]
        d = np.linalg.norm(r, axis=-1)
        r1, r2, r3 = r[:, :, 0], r[:, :, 1], r[:, :, 2]
        d1, d2, d3 = d[:, :, 0], d[:, :, 1], d[:, :, 2]
        num = np.einsum("nfi,nfi->nf", r1, np.cross(r2, r3))
        den = d1 * d2 * d3 + d1 * np.einsum("nfi,nfi->nf", r2, r3) + d2 * np.einsum("nfi,nfi->nf", r3, r1) \
            + d3 * np.einsum("nfi,nfi->nf", r1, r2)
        out[s] = 2.0 * np.arctan2(num, den).sum(axis=1)
    return out


def inside(mesh: Mesh, points) -> np.ndarray:
    """Whether each point lies inside the closed mesh (winding number > 1/2)."""
    return solid_angle_sum(mesh, points) > 2.0 * np.pi


def _point_triangle_distance(p: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance from points p (N, 3) to triangles c (F, 3, 3): (N, F). Ericson's closest-point
    test by regions (Real-Time Collision Detection, 5.1.5), vectorised."""
    a, b, cc = c[None, :, 0], c[None, :, 1], c[None, :, 2]
    P = p[:, None, :]
    ab, ac, ap = b - a, cc - a, P - a
    dot = lambda u, v: np.sum(u * v, axis=-1)  # noqa: E731
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = P - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = P - cc
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v = vb * denom
        w = vc * denom
        q = a + ab * v[..., None] + ac * w[..., None]  # interior (projection)
        # edges
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    cond = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (d6 >= 0) & (d5 <= d6),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),
    ]
    choice = [np.broadcast_to(a, q.shape), np.broadcast_to(b, q.shape), np.broadcast_to(cc, q.shape),
              a + ab * np.nan_to_num(t_ab)[..., None], a + ac * np.nan_to_num(t_ac)[..., None],
              b + (cc - b) * np.nan_to_num(t_bc)[..., None]]
    for k in range(5, -1, -1):  # the first matching region wins
        q = np.where(cond[k][..., None], choice[k], q)
    return np.linalg.norm(P - q, axis=-1)


def surface_distance(mesh: Mesh, points) -> np.ndarray:
    """Unsigned distance from each point (N, 3) to the mesh's surface (N,)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    out = np.empty(len(p))
    c = mesh.corners
    for s in _chunks(p, len(mesh.triangles), budget=1_000_000):
        out[s] = _point_triangle_distance(p[s], c).min(axis=1)
    return out


def mascon_grid(mesh: Mesh, spacing: float, GM: float, subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Mascons filling the mesh: ``(positions (N, 3), GM_k (N,))``.

    The nodes of a cubic grid of the given spacing (cell centres, the grid anchored at the
    origin) each stand for their cell's part inside the body: the cell is split into
    ``subdivisions**3`` sub-cells whose centres are tested with :func:`inside` (cells whose
    centre and corners are all inside, or all outside, count as full, or empty); a cell's
    mascon sits at the centroid of its inside sub-cells and its mass is proportional to their
    number (uniform density). Boundary cells so get partial masses at the right place, which
    removes most of the error of a plain clipped grid near the surface. The masses are then
    scaled to sum to ``GM`` exactly."""
    if not spacing > 0 or subdivisions < 1:
        raise ValueError(f"spacing must be > 0 and subdivisions >= 1, got {spacing}, {subdivisions}")
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    axes = [np.arange(np.floor(l / spacing) - 1, np.ceil(h / spacing) + 1) * spacing + 0.5 * spacing
            for l, h in zip(lo, hi)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    k = subdivisions
    off = ((np.arange(k) + 0.5) / k - 0.5) * spacing
    sub = np.stack(np.meshgrid(off, off, off, indexing="ij"), axis=-1).reshape(-1, 3)  # (k^3, 3)
    # a cell whose centre and 8 corners are all inside (outside) is taken as full (empty); the
    # others straddle the surface and are subdivided
    corners_ax = [np.concatenate([a - 0.5 * spacing, a[-1:] + 0.5 * spacing]) for a in axes]
    lattice = np.stack(np.meshgrid(*corners_ax, indexing="ij"), axis=-1)
    lin = inside(mesh, lattice.reshape(-1, 3)).reshape(lattice.shape[:3])
    cin = sum(lin[i:lin.shape[0] - 1 + i, j:lin.shape[1] - 1 + j, l:lin.shape[2] - 1 + l]
              for i in (0, 1) for j in (0, 1) for l in (0, 1)).reshape(-1).astype(int)
    cin += inside(mesh, centres).astype(int)
    full, mixed = cin == 9, (cin > 0) & (cin < 9)
    pos, cnt = [centres[full]], [np.full(int(full.sum()), float(len(sub)))]
    bc = centres[mixed]
    if len(bc):
        pts = (bc[:, None, :] + sub[None]).reshape(-1, 3)
        ins = inside(mesh, pts).reshape(len(bc), len(sub))
        n_in = ins.sum(axis=1)
        keep = n_in > 0
        cen = np.einsum("ck,kj->cj", ins[keep].astype(float), sub) / n_in[keep, None] + bc[keep]
        pos.append(cen)
        cnt.append(n_in[keep].astype(float))
    positions = np.concatenate(pos)
    w = np.concatenate(cnt)
    return positions, GM * w / w.sum()


def mascon_field(positions: np.ndarray, GMs: np.ndarray, points) -> tuple[np.ndarray, np.ndarray]:
    """Potential (N,) (U > 0) and acceleration (N, 3) of point masses GM_k at ``positions``."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    U = np.empty(len(p))
    g = np.empty((len(p), 3))
    for s in _chunks(p, len(GMs), budget=6_000_000):
        d = positions[None] - p[s, None, :]  # point -> mascon
        r = np.linalg.norm(d, axis=-1)
        U[s] = (GMs / r).sum(axis=1)
        g[s] = np.einsum("nk,nki->ni", GMs / r ** 3, d)
    return U, g
