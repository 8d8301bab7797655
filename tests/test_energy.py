"""Energy, gradient and Hessian against independent references.

Central finite differences, rigid-motion invariance, the rest state, a closed-form
StVK patch test, the paper's Eq. 10 pressure force, and the volume of a closed
polyhedron computed by scipy's convex hull.
"""
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from flexmold_jax import Material, Mesh, energy_gradient, energy_hessian, energy_parts, rectangle
from flexmold_jax.energy.pressure import signed_volume

MAT = Material(E=1.2e6, nu=0.45, h=3e-3, rho=1190.0)


def _bumped(mesh, rng, amp=0.01, noise=2e-4):
    V = mesh.V_rest.copy()
    V[:, 1] += amp * np.exp(-(V[:, 0] ** 2 + V[:, 2] ** 2) / 0.004) + 0.3 * V[:, 0] * V[:, 2]
    V += noise * rng.standard_normal(V.shape)
    return V


def _curved(mesh, R=0.25):
    s, z = mesh.V_rest[:, 0], mesh.V_rest[:, 2]
    return mesh.with_rest(np.stack([R * np.sin(s / R), R * np.cos(s / R) - R, z], 1))


@pytest.fixture(scope="module")
def meshes():
    flat = rectangle(0.12, 0.1, 7, 6, pattern="alternating", jitter=0.2, seed=3)
    return {"flat": flat, "curved": _curved(flat)}


def _total(mesh, V, p, bending=True):
    return float(energy_parts(mesh, MAT, V, p, 9.81, bending=bending)["total"])


@pytest.mark.parametrize("kind", ["flat", "curved"])
@pytest.mark.parametrize("bending", [True, False])
def test_gradient_and_hessian_match_central_differences(meshes, kind, bending, rng):
    mesh = meshes[kind]
    V = _bumped(mesh, rng) if kind == "flat" else mesh.V_rest + _bumped(mesh, rng) - mesh.V_rest
    p = -900.0
    g = np.asarray(energy_gradient(mesh, MAT, V, p, bending=bending))
    H = energy_hessian(mesh, MAT, V, p, bending=bending)
    for _ in range(3):
        v = rng.standard_normal(V.size)
        v /= np.linalg.norm(v)
        errs = []
        for eps in (1e-5, 1e-6, 1e-7):
            fd = (_total(mesh, V.ravel() + eps * v, p, bending) - _total(mesh, V.ravel() - eps * v, p, bending)) / (2 * eps)
            errs.append(abs(fd - g @ v) / max(np.linalg.norm(g), 1e-12))
        assert min(errs) < 1e-7, errs
        eps = 1e-6
        gp = np.asarray(energy_gradient(mesh, MAT, V.ravel() + eps * v, p, bending=bending))
        gm = np.asarray(energy_gradient(mesh, MAT, V.ravel() - eps * v, p, bending=bending))
        Hv_fd = (gp - gm) / (2 * eps)
        assert np.linalg.norm(Hv_fd - H @ v) <= 1e-6 * np.linalg.norm(H @ v)
    assert abs(H - H.T).max() <= 1e-12 * abs(H).max()


def test_elastic_energy_is_rigid_motion_invariant(meshes, rng):
    mesh = meshes["curved"]
    V = _bumped(mesh, rng)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    W = V @ Q.T + np.array([0.3, -1.2, 0.7])
    a, b = energy_parts(mesh, MAT, V, 0.0, 0.0), energy_parts(mesh, MAT, W, 0.0, 0.0)
    for key in ("stretch", "bend"):
        assert abs(float(a[key]) - float(b[key])) <= 1e-11 * abs(float(a[key]))
    # the gradient rotates with the body
    ga = np.asarray(energy_gradient(mesh, MAT, V, 0.0, 0.0)).reshape(-1, 3)
    gb = np.asarray(energy_gradient(mesh, MAT, W, 0.0, 0.0)).reshape(-1, 3)
    assert np.abs(ga @ Q.T - gb).max() <= 1e-9 * np.abs(ga).max()


@pytest.mark.parametrize("kind", ["flat", "curved"])
def test_rest_state_has_zero_elastic_energy_and_gradient(meshes, kind):
    mesh = meshes[kind]
    parts = energy_parts(mesh, MAT, mesh.V_rest, 0.0, 0.0)
    assert float(parts["stretch"]) == 0.0 and abs(float(parts["bend"])) < 1e-30
    g = np.asarray(energy_gradient(mesh, MAT, mesh.V_rest, 0.0, 0.0))
    assert np.all(np.isfinite(g)) and np.abs(g).max() < 1e-12
    H = energy_hessian(mesh, MAT, mesh.V_rest, 0.0, 0.0)
    assert np.all(np.isfinite(H.data))


def test_uniform_stretch_matches_closed_form_stvk():
    mesh = rectangle(0.2, 0.1, 5, 4, pattern="alternating")
    ex, ez = 0.03, -0.01
    V = mesh.V_rest * np.array([1 + ex, 1.0, 1 + ez])
    Exx, Ezz = 0.5 * ((1 + ex) ** 2 - 1), 0.5 * ((1 + ez) ** 2 - 1)
    alpha = MAT.E * MAT.nu / (1 - MAT.nu**2)
    beta = MAT.E / (2 * (1 + MAT.nu))
    closed = 0.2 * 0.1 * MAT.h * (0.5 * alpha * (Exx + Ezz) ** 2 + beta * (Exx**2 + Ezz**2))
    parts = energy_parts(mesh, MAT, V, 0.0, 0.0)
    assert abs(float(parts["stretch"]) - closed) <= 1e-12 * closed
    assert abs(float(parts["bend"])) < 1e-25


def test_pressure_force_is_eq10_at_interior_vertices(meshes, rng):
    mesh = meshes["flat"]
    V = _bumped(mesh, rng)
    p = -1234.0
    mat0 = Material(E=1.0, nu=0.3, h=1e-3, rho=0.0)  # isolate pressure from elasticity
    g_full = np.asarray(energy_gradient(mesh, mat0, V, p, 0.0, bending=False)).reshape(-1, 3)
    g_el = np.asarray(energy_gradient(mesh, mat0, V, 0.0, 0.0, bending=False)).reshape(-1, 3)
    force = -(g_full - g_el)
    # Eq. 10: f_i = p/3 sum_{faces at i} A_e n_e, with A_e n_e = (e1 x e2) / 2
    x = V[mesh.F]
    an = 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    eq10 = np.zeros_like(V)
    for c in range(3):
        np.add.at(eq10, mesh.F[:, c], p / 3 * an)
    inner = ~mesh.boundary_vertex
    assert np.abs(force[inner] - eq10[inner]).max() <= 1e-12 * np.abs(eq10).max()


def _icosphere(level=2, r=0.37):
    t = (1 + 5**0.5) / 2
    V = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    F = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
         (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    V = [np.array(v, float) / np.linalg.norm(v) for v in V]
    for _ in range(level):
        cache, F2 = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = V[a] + V[b]
                V.append(m / np.linalg.norm(m))
                cache[key] = len(V) - 1
            return cache[key]
        for a, b, c in F:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            F2 += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        F = F2
    return r * np.array(V), np.array(F)


def test_signed_volume_of_closed_sphere_is_enclosed_volume():
    V, F = _icosphere()
    mesh = Mesh.from_arrays(V, F)  # also validates the closed, consistently oriented mesh
    vol = float(signed_volume(jnp.asarray(V) + 0.1, jnp.asarray(F)))  # origin-independent when closed
    assert abs(vol - ConvexHull(V).volume) <= 1e-12 * vol
    assert mesh.boundary_vertex.sum() == 0


@pytest.mark.parametrize("kind", ["flat", "curved"])
@pytest.mark.parametrize("bending, p", [(True, -900.0), (False, -900.0), (True, 0.0)])
def test_closed_form_element_hessians_equal_autodiff(meshes, kind, bending, p, rng):
    import jax.numpy as jnp

    from flexmold_jax.energy import shell_params, terms_for, topology
    from flexmold_jax.energy.element_hessian import element_hessians_fast
    from flexmold_jax.energy.hessian import element_hessians

    mesh = meshes[kind]
    x = jnp.asarray(_bumped(mesh, rng).ravel())
    params = shell_params(mesh, MAT, p, 9.81)
    terms = terms_for(params.material, p, 9.81, bending)
    for project in (False, True):
        a = np.asarray(element_hessians(x, params, topology(mesh), terms, project=project))
        b = np.asarray(element_hessians_fast(x, params, topology(mesh), terms, project=project))
        assert np.linalg.norm(a - b) <= 1e-12 * np.linalg.norm(a)


@pytest.mark.parametrize("bending", [True, False])
def test_blocked_energy_and_gradient_equal_the_fused_sum(meshes, bending, rng):
    """Blocks of faces (the last one padded) give the fused autodiff energy and gradient, and
    their tangents with respect to pressure, rest shape and load, to round-off."""
    import dataclasses

    import jax

    from flexmold_jax.energy import shell_params, terms_for, topology, total_energy
    from flexmold_jax.energy.blocked import energy_and_gradient_blocked, energy_blocked, rest_geometry_blocked
    from flexmold_jax.energy.shell import rest_geometry

    mesh = meshes["curved"]
    assert mesh.n_faces % 32 != 0  # several blocks of 32, the last one padded
    x = jnp.asarray(_bumped(mesh, rng).ravel())
    params = shell_params(mesh, MAT, -900.0, 9.81, load=jnp.asarray(rng.random(mesh.n_vertices)))
    terms, topo = terms_for(params.material, -900.0, 9.81, bending), topology(mesh)
    E, g = jax.value_and_grad(total_energy)(x, params, topo, terms)
    rest = rest_geometry_blocked(topo, params.V_rest, block=32)
    for a, b in zip(rest, rest_geometry(topo, params.V_rest)):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14 * float(jnp.abs(b).max()))
    for r in (None, rest):
        Eb, gb = energy_and_gradient_blocked(x, params, topo, terms, r, block=32)
        assert abs(Eb - E) <= 1e-13 * abs(E) and abs(energy_blocked(x, params, topo, terms, r, block=32) - E) <= 1e-13 * abs(E)
        assert float(jnp.abs(gb - g).max()) <= 1e-13 * float(jnp.abs(g).max())
    with_ = lambda p, Vr, load: dataclasses.replace(params, p=p, V_rest=Vr, load=load)  # noqa: E731
    args = (params.p, params.V_rest, params.load)
    tangents = (jnp.asarray(3.0), jnp.asarray(1e-3 * rng.standard_normal(mesh.V_rest.shape)),
                jnp.asarray(rng.random(mesh.n_vertices)))
    fused = lambda *a: jax.grad(total_energy)(x, with_(*a), topo, terms)  # noqa: E731
    blocked = lambda *a: energy_and_gradient_blocked(x, with_(*a), topo, terms, block=32)[1]  # noqa: E731
    d_ref, d = jax.jvp(fused, args, tangents)[1], jax.jvp(blocked, args, tangents)[1]
    assert float(jnp.abs(d - d_ref).max()) <= 1e-12 * float(jnp.abs(d_ref).max())
