"""The exact polyhedron gravity (ettcli.model.polyhedron) against independent references, and the
comet's mascon field against it.

References: Gauss-Legendre cubature of G rho / |r - r'| over a cube and a tetrahedron (an
independent evaluation of the same integral), the point-mass limit and the cube's vanishing
quadrupole far away, finite differences of the potential, the Laplacian (-4 pi G rho inside,
0 outside) and the shape model's stated volume and principal axes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ettcli.model.polyhedron import (Mesh, field, inside, load_mesh, mascon_field, mascon_grid, solid_angle_sum,
                                surface_distance, volume_properties)

ROOT = Path(__file__).resolve().parents[1]
SHAPE = ROOT / "cases" / "comet_67p" / "shape"
GM_67P = 666.2


def cube(half: float = 1.0, shift=(0.0, 0.0, 0.0)) -> Mesh:
    """The cube [-half, half]^3 + shift as 12 outward triangles."""
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    idx = {tuple(v): i for i, v in enumerate(V)}
    T = []
    for ax in range(3):
        for s in (-1, 1):
            o = [a for a in range(3) if a != ax]
            q = []
            for u, w in [(-1, -1), (1, -1), (1, 1), (-1, 1)]:
                p = [0, 0, 0]
                p[ax], p[o[0]], p[o[1]] = s, u, w
                q.append(idx[tuple(p)])
            tri = [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
            if np.cross(V[q[1]] - V[q[0]], V[q[2]] - V[q[0]])[ax] * s < 0:
                tri = [[t[0], t[2], t[1]] for t in tri]
            T += tri
    return Mesh(V * half + np.asarray(shift, float), np.array(T))


def tetrahedron() -> Mesh:
    """An irregular tetrahedron (no face parallel to an axis), outward faces."""
    V = np.array([[0.1, -0.2, 0.0], [1.3, 0.1, -0.2], [0.2, 1.1, 0.3], [0.4, 0.3, 1.2]])
    T = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    m = Mesh(V, T)
    assert volume_properties(m)[0] > 0  # orientation: outward
    return m


def cube_cubature(p, n=48):
    """U and g of the unit-density cube [-1, 1]^3 (G rho = 1) at an outside point p, by an
    n^3 Gauss-Legendre rule (the integrand is analytic on the cube when p is outside)."""
    x, w = np.polynomial.legendre.leggauss(n)
    X = np.stack(np.meshgrid(x, x, x, indexing="ij"), -1).reshape(-1, 3)
    W = (w[:, None, None] * w[None, :, None] * w[None, None, :]).reshape(-1)
    d = X - p
    r = np.linalg.norm(d, axis=1)
    return np.sum(W / r), np.sum((W / r ** 3)[:, None] * d, axis=0)


def tetra_cubature(mesh, p, n=48):
    """U and g of the unit-density tetrahedron at an outside point p: Gauss-Legendre on the unit
    cube mapped by collapsed (Duffy) coordinates, Jacobian 6 V (1 - s)^2 (1 - t)."""
    v0, v1, v2, v3 = mesh.vertices
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = 0.5 * (x + 1), 0.5 * w
    s, t, u = (a.reshape(-1) for a in np.meshgrid(x, x, x, indexing="ij"))
    W = (w[:, None, None] * w[None, :, None] * w[None, None, :]).reshape(-1)
    l1, l2, l3 = s, (1 - s) * t, (1 - s) * (1 - t) * u
    X = v0 + l1[:, None] * (v1 - v0) + l2[:, None] * (v2 - v0) + l3[:, None] * (v3 - v0)
    jac = abs(np.linalg.det(np.stack([v1 - v0, v2 - v0, v3 - v0]))) * (1 - s) ** 2 * (1 - t)
    d = X - p
    r = np.linalg.norm(d, axis=1)
    return np.sum(W * jac / r), np.sum((W * jac / r ** 3)[:, None] * d, axis=0)


@pytest.fixture(scope="module")
def comet():
    return load_mesh(SHAPE / "vertices.csv", SHAPE / "triangles.csv")


def points_above(mesh, n, lo=250.0, hi=5000.0, seed=7):
    """Seeded points at a distance in [lo, hi] from the surface, outside: a random surface point
    (area-weighted) moved along its face's normal by a log-uniform height, then kept if its true
    distance to the surface (which a concave body can make smaller) is still in [lo, hi]."""
    rng = np.random.default_rng(seed)
    c = mesh.corners
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    m = 4 * n
    f = rng.choice(len(area), size=m, p=area / area.sum())
    u, v = rng.random((2, m))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    base = c[f, 0] + u[:, None] * (c[f, 1] - c[f, 0]) + v[:, None] * (c[f, 2] - c[f, 0])
    pts = base + np.exp(rng.uniform(np.log(lo), np.log(hi), m))[:, None] * mesh.normals[f]
    d = surface_distance(mesh, pts)
    ok = (d >= lo) & (d <= hi) & ~inside(mesh, pts)
    assert ok.sum() >= n
    return pts[ok][:n], d[ok][:n]


# --- the oracle against independent references --------------------------------------------------
@pytest.mark.parametrize("p", [[1.6, 0.3, -0.2], [1.5, 1.5, 1.5], [0.2, -0.4, 2.0]])
def test_cube_against_cubature(p):
    """Outside points 0.5-0.9 half-widths from the cube: a 48^3 Gauss rule converges
    geometrically there (checked: 40^3 and 48^3 agree to ~1e-14), so 1e-12 relative is the
    oracle's own rounding plus margin."""
    p = np.array(p)
    U, g, lap = field(cube(), p, 1.0)
    Uq, gq = cube_cubature(p)
    assert abs(U[0] - Uq) < 1e-12 * Uq
    assert np.linalg.norm(g[0] - gq) < 1e-12 * np.linalg.norm(gq)
    assert abs(lap[0]) < 1e-12  # outside: Laplace's equation


@pytest.mark.parametrize("p", [[1.0, 1.2, 0.9], [-0.3, 0.2, -0.4], [0.5, -0.6, 1.3]])
def test_tetrahedron_against_cubature(p):
    """An irregular tetrahedron (general face and edge orientations), points 0.3-0.8 from it:
    the collapsed-coordinate Gauss rule converges geometrically; 1e-11 relative."""
    m = tetrahedron()
    p = np.array(p)
    assert not inside(m, p)[0]
    U, g, _ = field(m, p, 1.0)
    Uq, gq = tetra_cubature(m, p)
    assert abs(U[0] - Uq) < 1e-11 * Uq
    assert np.linalg.norm(g[0] - gq) < 1e-11 * np.linalg.norm(gq)


def test_cube_far_field_point_mass_and_no_quadrupole():
    """Far away U -> G M / r. A cube's inertia is isotropic, so its quadrupole vanishes and the
    relative deviation from the point mass falls as r^-4 (the first non-zero term is the
    hexadecapole): doubling r must divide it by 16 (within 2 %, the r^-6 term)."""
    d = np.array([0.3, -0.5, 0.81])
    d /= np.linalg.norm(d)
    dev = []
    for r in (10.0, 20.0):
        U, g, _ = field(cube(), r * d, 1.0)
        dev.append(U[0] / (8.0 / r) - 1.0)
        assert np.linalg.norm(g[0] + 8.0 * d / r ** 2) < 1e-3 * 8.0 / r ** 2
    assert abs(dev[0]) < 1e-4
    assert dev[0] / dev[1] == pytest.approx(16.0, rel=0.02)


def test_solid_angles_and_laplacian_inside_outside(comet):
    """sum of solid angles = 4 pi inside, 0 outside (to rounding), and the Laplacian of U by
    central differences of g (step 1 m; truncation ~ h^2 |g'''| ~ 1e-12 relative) equals
    -4 pi G rho inside, 0 outside, to 1e-6 of 4 pi G rho (rounding eps |g| / h)."""
    V, _, _ = volume_properties(comet)
    G_rho = GM_67P / V
    p_in = np.array([[0.0, 0.0, 0.0], [100.0, -1500.0, 200.0]])
    p_out = np.array([[0.0, 0.0, 3000.0], [2500.0, 1000.0, -800.0]])
    assert inside(comet, p_in).all() and not inside(comet, p_out).any()
    np.testing.assert_allclose(solid_angle_sum(comet, p_in), 4 * np.pi, rtol=1e-12)
    np.testing.assert_allclose(solid_angle_sum(comet, p_out), 0.0, atol=1e-12)
    h = 1.0
    for p, want in ((p_in, -4 * np.pi * G_rho), (p_out, 0.0)):
        lap = np.zeros(len(p))
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            lap += (field(comet, p + e, G_rho)[1][:, k] - field(comet, p - e, G_rho)[1][:, k]) / (2 * h)
        np.testing.assert_allclose(lap, want, atol=1e-6 * 4 * np.pi * G_rho)
        np.testing.assert_allclose(field(comet, p, G_rho)[2], want, atol=1e-12 * 4 * np.pi * G_rho)


def test_acceleration_is_gradient_of_potential(comet):
    """g = grad U by fourth-order central differences (step 2 m) at points 250 m-5 km above
    67P: truncation h^4 |U^(5)| / 30 ~ G rho h^4 / (30 d^3) ~ 1e-15 m/s^2 at d = 250 m, and
    rounding of the oracle's cancelling sums (~1e-14 in U) over h ~ 5e-15, both ~1e-10 of
    |g| ~ 3e-5 m/s^2; 1e-8 relative leaves a margin while catching any sign or factor error."""
    V, _, _ = volume_properties(comet)
    G_rho = GM_67P / V
    pts, _ = points_above(comet, 6)
    g = field(comet, pts, G_rho)[1]
    h = 2.0

    def U(q):
        return field(comet, q, G_rho)[0]

    fd = np.stack([(8 * (U(pts + h * e) - U(pts - h * e)) - (U(pts + 2 * h * e) - U(pts - 2 * h * e))) / (12 * h)
                   for e in np.eye(3)], axis=1)
    assert np.all(np.linalg.norm(fd - g, axis=1) < 1e-8 * np.linalg.norm(g, axis=1))


def test_shape_matches_its_provenance(comet):
    """The README's claims: 916 vertices, 1,828 triangles, closed (V - E + F = 2), volume
    18.38 km^3 (to its 4 digits), origin at the centre of mass (< 1 m of a 5 km body) and
    principal axes along x, y, z with z the largest moment and y the smallest (off-diagonal
    products of inertia < 1e-3 of the diagonal)."""
    assert comet.vertices.shape == (916, 3) and comet.triangles.shape == (1828, 3)
    edges = {tuple(sorted((int(t[i]), int(t[(i + 1) % 3])))) for t in comet.triangles for i in range(3)}
    assert len(comet.vertices) - len(edges) + len(comet.triangles) == 2
    V, c, inertia = volume_properties(comet)
    assert V / 1e9 == pytest.approx(18.38, abs=0.005)
    assert np.linalg.norm(c) < 1.0
    d = np.diag(inertia)
    assert d[2] > d[0] > d[1]
    assert np.max(np.abs(inertia - np.diag(d))) < 1e-3 * d.min()


# --- the mascon filling ------------------------------------------------------------------------
def test_mascon_grid_partial_cells_exact_on_a_shifted_cube():
    """A cube shifted by 1/4 of the spacing: its faces fall on sub-cell boundaries (4^3
    sub-cells), so the inside volume of every cell is counted exactly: the masses sum to GM, and
    the mascons' centre of mass is the cube's centre (to rounding, 1e-12), although the grid
    is not aligned with the cube."""
    shift = np.array([0.125, 0.125, 0.125])
    m = cube(1.0, shift)
    pos, gm = mascon_grid(m, 0.5, 3.0, subdivisions=4)
    assert gm.sum() == pytest.approx(3.0, rel=1e-14)
    np.testing.assert_allclose(gm @ pos / gm.sum(), shift, atol=1e-12)
    assert np.all(inside(m, pos))


def test_mascon_field_is_gradient_of_its_potential():
    """Point masses: g = grad U by central differences, step 1e-4 with masses ~1 to 4 units away
    (truncation (h/d)^2 ~ 1e-8, rounding eps U / h ~ 1e-11), so 1e-7 relative."""
    rng = np.random.default_rng(3)
    pos, gm = rng.normal(size=(20, 3)), rng.uniform(0.5, 1.5, 20)
    p = np.array([[3.0, -2.0, 1.5], [0.5, 4.0, -1.0]])
    U, g = mascon_field(pos, gm, p)
    h = 1e-4
    fd = np.stack([(mascon_field(pos, gm, p + h * e)[0] - mascon_field(pos, gm, p - h * e)[0]) / (2 * h)
                   for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(fd, g, rtol=1e-7)


def comet_mascons():
    data = np.loadtxt(SHAPE / "mascons.csv", delimiter=",", skiprows=1)
    return data[:, :3], data[:, 3]


def test_shipped_mascons_are_the_homogeneous_body(comet):
    """The shipped mascons (make_mascons.py, 200 m grid): total GM 666.2 exactly (1e-13),
    centre of mass within 2 m of the mesh's (the grid's partial cells are resolved to 50 m
    sub-cells), and every mascon inside the mesh but for partial cells on concave surface
    where the inside part's centroid falls just outside (measured: 2 of 2,973, 1 m and 9 m
    out, 6 % and 11 % of a full cell's mass): at most 5, within 25 m (half a sub-cell)."""
    pos, gm = comet_mascons()
    assert gm.sum() == pytest.approx(GM_67P, rel=1e-13)
    out = ~inside(comet, pos)
    assert out.sum() <= 5
    assert np.all(surface_distance(comet, pos[out]) < 25.0)
    _, c, _ = volume_properties(comet)
    assert np.linalg.norm(gm @ pos / gm.sum() - c) < 2.0


def test_shipped_mascons_against_the_polyhedron(comet):
    """The field the dynamics use against the exact polyhedron at 300 seeded points 250 m to
    5 km from the surface. Measured (cases/comet_67p/README.md, 1,000 points): acceleration
    relative error max 0.21 %, rms 0.044 %; potential max 0.039 %. Bounds: 0.25 % / 0.06 % /
    0.05 %, the measured values plus a margin for the different sample."""
    pos, gm = comet_mascons()
    V, _, _ = volume_properties(comet)
    pts, _ = points_above(comet, 300)
    U, g, _ = field(comet, pts, GM_67P / V)
    Um, gmv = mascon_field(pos, gm, pts)
    e = np.linalg.norm(gmv - g, axis=1) / np.linalg.norm(g, axis=1)
    assert e.max() < 2.5e-3
    assert np.sqrt(np.mean(e ** 2)) < 6e-4
    assert np.max(np.abs(Um - U) / U) < 5e-4


def _tetra_files(tmp_path, triangles):
    (tmp_path / "v.csv").write_text("x,y,z\n0,0,0\n1,0,0\n0,1,0\n0,0,1\n")
    (tmp_path / "t.csv").write_text("i,j,k\n" + "".join(f"{a},{b},{c}\n" for a, b, c in triangles))
    return tmp_path / "v.csv", tmp_path / "t.csv"


OUTWARD = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


@pytest.mark.parametrize("triangles,words", [
    ([(a, c, b) for a, b, c in OUTWARD], "wound inward"),  # every triangle reversed
    (OUTWARD[:3], "not closed"),  # a face missing
    ([OUTWARD[0], (0, 3, 1)] + OUTWARD[2:], "same direction"),  # one triangle reversed
])
def test_a_mesh_that_is_open_or_wound_inward_is_refused(tmp_path, triangles, words):
    """The field and the signed distance assume a closed, outward mesh: an inverted tetrahedron
    gave +0.577 at its centre for -0.577, an open one was accepted."""
    load_mesh(*_tetra_files(tmp_path, OUTWARD))  # the outward tetrahedron is read
    with pytest.raises(ValueError, match=words):
        load_mesh(*_tetra_files(tmp_path, triangles))


def test_a_mesh_file_that_is_not_a_regular_file_is_refused(tmp_path):
    """vertices: /dev/zero made ett generate read forever."""
    v, t = _tetra_files(tmp_path, OUTWARD)
    with pytest.raises(ValueError, match="/dev/zero is not a regular file"):
        load_mesh("/dev/zero", t)
