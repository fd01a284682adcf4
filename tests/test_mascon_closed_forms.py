"""The mascon field's regrouped expressions and its closed-form gravity-gradient product
(ettcli.model.gravity), and BGOE's costate equations built with them (ettcli.generators.bgoe),
each against a reference that does not share their code: a long-double numpy sum, central
finite differences of the numpy field, heyoka's own ``model.mascon`` differentiated
symbolically, and BGOE's costates by plain symbolic differentiation of the Hamiltonian."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ettcli.model.gravity import load_mascons, mascon_expressions, mascon_hessian_product
from ettcli.model.polyhedron import mascon_field

ROOT = Path(__file__).resolve().parents[1]
FIELD = ROOT / "cases" / "comet_67p" / "shape" / "mascons_500.csv"  # the BGOE field: 262 mascons


def _points(pos, n, seed, r_lo=1500.0, r_hi=5000.0, clearance=150.0):
    """n points 1.5-5 km from the origin and at least ``clearance`` from every mascon."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(4 * n, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(r_lo, r_hi, (4 * n, 1))
    near = np.linalg.norm(p[:, None, :] - pos[None], axis=-1).min(axis=1)
    p = p[near >= clearance][:n]
    assert len(p) == n
    return p


@pytest.fixture(scope="module")
def compiled():
    """One compiled function of (x, y, z, psi): the regrouped g and U, the closed-form
    psi^T dg/dp, and heyoka's model.mascon field with its symbolic gradient product."""
    import heyoka as hy

    pos, gm = load_mascons(FIELD, "field")
    x, y, z, a, b, c = hy.make_vars("x", "y", "z", "a", "b", "c")
    g, U = mascon_expressions(pos, gm, [x, y, z])
    hvp = mascon_hessian_product(pos, gm, [x, y, z], [a, b, c])
    rhs = dict((str(v), e) for v, e in hy.model.mascon(Gconst=1.0, masses=list(map(float, gm)), positions=pos,
                                                        omega=[0.0, 0.0, 0.0]))
    g_hy = [rhs[k] for k in ("vx", "vy", "vz")]
    hvp_hy = [hy.diff(a * g_hy[0] + b * g_hy[1] + c * g_hy[2], v) for v in (x, y, z)]
    cf = hy.cfunc(g + [U] + hvp + hvp_hy, vars=[x, y, z, a, b, c], compact_mode=True)

    def f(p, psi):
        o = cf(np.ascontiguousarray(np.column_stack([p, psi]).T)).T
        return o[:, :3], o[:, 3], o[:, 4:7], o[:, 7:10]

    return pos, gm, f


def test_regrouped_field_against_a_long_double_sum(compiled):
    """g and U against the same sum in long double (an independent evaluation, 80-bit
    here): the regrouping's rounding is ~|r'|/|d| ulps (module docstring: <= 185 ulps,
    3.9e-14, measured on 20,000 such points), so 1e-13 of the largest component holds it
    with a margin of ~2.5x, and catches any wrong term (one mascon of 262 is ~1e-3 of g)."""
    pos, gm, f = compiled
    p = _points(pos, 400, 1)
    g, U, _, _ = f(p, np.zeros((len(p), 3)))
    d = pos[None].astype(np.longdouble) - p[:, None, :].astype(np.longdouble)
    r = np.sqrt((d ** 2).sum(-1))
    g_ref = np.einsum("nk,nki->ni", gm / r ** 3, d).astype(np.float64)
    U_ref = (gm / r).sum(axis=1).astype(np.float64)
    scale = np.abs(g_ref).max(axis=1, keepdims=True)
    assert np.all(np.abs(g - g_ref) <= 1e-13 * scale)
    np.testing.assert_allclose(U, U_ref, rtol=1e-14, atol=0)  # U is not regrouped: a plain sum


def test_gradient_product_against_finite_differences(compiled):
    """psi^T dg/dp against central differences of the numpy field (polyhedron.mascon_field,
    written apart from the heyoka expressions), step 1 m at >= 150 m from any mascon: the
    truncation error is ~(h/d)^2 ~ 4e-5 of the tensor's size, rounding ~eps |g| d / h ~ 3e-14;
    2e-4 of the largest component holds both (a sign or factor error is O(1))."""
    pos, gm, f = compiled
    p = _points(pos, 60, 2)
    rng = np.random.default_rng(3)
    psi = rng.normal(size=(len(p), 3))
    _, _, hvp, _ = f(p, psi)
    h = 1.0
    fd = np.empty_like(hvp)
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        gp = mascon_field(pos, gm, p + e)[1]
        gm_ = mascon_field(pos, gm, p - e)[1]
        fd[:, j] = np.einsum("ni,ni->n", psi, (gp - gm_) / (2 * h))  # (psi^T dg/dp)_j = psi . dg/dp_j
    scale = np.abs(fd).max(axis=1, keepdims=True)
    assert np.all(np.abs(hvp - fd) <= 2e-4 * scale)


def test_gradient_product_against_heyokas_field_differentiated(compiled):
    """The closed form against heyoka's symbolic derivative of its own model.mascon field (no
    shared code: a different form of g, differentiated by heyoka). Both are double sums of
    the same 262 terms; the closed form's regrouping loses ~|r'|/|d| ulps as g's does, so
    1e-12 of the largest component."""
    pos, gm, f = compiled
    p = _points(pos, 400, 4)
    psi = np.random.default_rng(5).normal(size=(len(p), 3))
    _, _, hvp, hvp_hy = f(p, psi)
    scale = np.abs(hvp_hy).max(axis=1, keepdims=True)
    assert np.all(np.abs(hvp - hvp_hy) <= 1e-12 * scale)


CASE = """name: chain_rule_toy
state: [x, y, z, vx, vy, vz, m]
parameters: {w: 0.5, Tmax: 1.0, c: 2.0, k: 0.05, u: 0.0, ix: 0.0, iy: 0.0, iz: 1.0}
gravity: {kind: mascons, file: m.csv, position: [POSITION], acceleration: [gx, gy, gz], potential: U}
dynamics:
  x: vx
  y: vy
  z: vz
  vx: GX + 2*w*vy + w**2*x + Tmax*u*ix/m
  vy: GY - 2*w*vx + w**2*y + Tmax*u*iy/m
  vz: GZ + Tmax*u*iz/m
  m: -Tmax*u/c
initial_state: {x: 0.0, y: 0.0, z: 1.2, vx: 0.0, vy: 0.0, vz: 0.0, m: 1.0}
event: {time: 1.0}
expansion: {variables: [x], order: 1}
"""
HAMILTONIAN = """name: hamiltonian_toy
state: [x, y, z, px, py, pz, m, pm]
parameters: {Tmax: 1.0, c: 2.0, u: 0.0, ix: 0.0, iy: 0.0, iz: 1.0}
gravity: {kind: mascons, file: m.csv, position: [x, y, z], acceleration: [gx, gy, gz], potential: U}
hamiltonian:
  coordinates: [x, y, z, m]
  momenta: [px, py, pz, pm]
  expression: 0.5*(px**2 + py**2 + pz**2) - U - Tmax*u*(ix*x + iy*y + iz*z) - Tmax*u*pm/c
initial_state: {x: 0.0, y: 0.0, z: 1.2, px: 0.0, py: 0.0, pz: 0.0, m: 1.0, pm: 0.0}
event: {time: 1.0}
expansion: {variables: [x], order: 1}
"""
TARGET = dict(x=0.1, y=-0.2, z=1.2, vx=0.0, vy=0.0, vz=-0.05)


def _case(position="x, y, z", gx="gx", gy="gy", gz="gz"):
    return CASE.replace("POSITION", position).replace("GX", gx).replace("GY", gy).replace("GZ", gz)


@pytest.mark.parametrize("text, mass_flow", [
    (_case(), "Tmax/c"),  # the comet case's form
    # a non-identity position; g non-linear; U used
    (_case("2*x - 0.1, y + 0.3*z, z", gz="gz*(1 + k*gx) + k*U*z"), "Tmax/c"),
    (_case(), "Tmax/c*(1 + 0.1*U)"),  # the field in the mass flow too
    (_case(gx="0.0", gy="0.0", gz="0.0"), "Tmax/c*(1 + 0.1*U)"),  # the field in the mass flow only
    # dynamics from a Hamiltonian with the potential in it (a review: the chain rule had dropped
    # the field's gradient there, every costate of the position wrong)
    (HAMILTONIAN, "Tmax/c"),
], ids=["comet-form", "chain-rule", "mass-flow-too", "mass-flow-only", "hamiltonian"])
def test_bgoe_costates_equal_plain_differentiation(tmp_path, text, mass_flow):
    """BGOE's costate equations (with the closed-form field gradient where it applies) equal
    heyoka's symbolic differentiation of the same Hamiltonian (built from the same regrouped
    field: only the differentiation differs), at random state-costates: to 1e-12 of each
    equation's largest value (both are double sums of a few terms per mascon)."""
    import heyoka as hy

    import ettcli.generators.bgoe as bgoe
    from ettcli.io.case import load_case

    (tmp_path / "case.yaml").write_text(text)
    (tmp_path / "m.csv").write_text("x,y,z,GM\n0.3,0,0,0.5\n-0.3,0.1,0,0.4\n0.0,-0.2,0.1,0.3\n")
    case = load_case(tmp_path / "case.yaml")
    hamiltonian = text is HAMILTONIAN
    target = dict(x=0.1, y=-0.2, z=1.2, px=0.0, py=0.0, pz=-0.05, pm=0.0) if hamiltonian else TARGET
    spec = bgoe.BgoeSpec(throttle="u", direction=["ix", "iy", "iz"], mass="m", mass_flow=mass_flow,
                         target=target, final_mass=(0.5, 1.0), duration=1.5, epsilon=0.1, points_per_arc=5,
                         arcs=2, seed=3)
    prob = bgoe.build_problem(case, spec)
    n = prob.n
    names = list(case.model.parameters)  # the case's parameters are heyoka's par[0], par[1], ...
    # the reference: -dH/dx of the Hamiltonian with u and i free (h_free), by heyoka, evaluated
    # with those parameters set to u*, i* at each point (as build_problem substitutes them)
    ref = [-hy.diff(prob.h_free, hy.expression(s)) for s in prob.state_names]
    cf = hy.cfunc([e for _, e in prob.ode[n:]] + ref + [prob.controls[0]], vars=[v for v, _ in prob.ode],
                  compact_mode=True)
    rng = np.random.default_rng(7)
    Y = np.column_stack([rng.uniform(-1.5, 1.5, (200, 3)) + [0, 0, 2.0], rng.normal(0, 0.3, (200, 3)),
                         rng.uniform(0.6, 1.0, 200)] + ([rng.normal(0, 0.3, 200)] if hamiltonian else [])
                        + [rng.normal(0, 1.0, (200, n))])
    P = np.repeat(prob.par_values[:cf.nparams, None], len(Y), 1)
    out = cf(np.ascontiguousarray(Y.T), pars=P)
    lv = Y[:, [n + k for k in prob.velocity]]
    # (parameters past the last one the equations use are not the compiled function's)
    for name, value in [(spec.throttle, out[-1])] + list(zip(spec.direction, -lv.T / np.linalg.norm(lv, axis=1))):
        if names.index(name) < cf.nparams:
            P[names.index(name)] = value
    got = out[:n]
    want = cf(np.ascontiguousarray(Y.T), pars=P)[n:2 * n]
    scale = np.abs(want).max(axis=1, keepdims=True)
    assert np.all(scale[:3] > 0)  # the position costates, where the field's gradient enters (a row that is 0 must stay 0)
    assert np.all(np.abs(got - want) <= 1e-12 * scale)
