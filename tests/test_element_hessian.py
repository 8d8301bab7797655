"""Closed-form element Hessians (energy/element_hessian.py) against autodiff.

Random small meshes (flat jittered and a curved cylinder-patch rest shape),
random deformed positions, boundary faces included: ``element_hessians_fast``
must equal ``element_hessians`` (``jax.hessian`` of the element energy) to
rounding, with and without bending and pressure, and with ``project=True``.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexmold_jax import Material, rectangle
from flexmold_jax.energy.api import shell_params, topology
from flexmold_jax.energy.element_hessian import element_hessians_fast, face_hessian, rest_geometry_fast
from flexmold_jax.energy.hessian import element_hessians, project_psd
from flexmold_jax.energy.shell import Terms, element_positions, rest_geometry

MAT = Material(E=1.2e6, nu=0.45, h=3e-3, rho=1190.0)
RTOL = 1e-11


def _cylinder(mesh, R=0.15):
    s, z = mesh.V_rest[:, 0], mesh.V_rest[:, 2]
    return mesh.with_rest(np.stack([R * np.sin(s / R), R * np.cos(s / R) - R, z], 1))


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(7)
    flat = rectangle(0.2, 0.2, 7, 6, pattern="alternating", jitter=0.2, seed=1)
    # same grid size as ``flat``: both meshes share the compiled programs
    curved = _cylinder(rectangle(0.2, 0.15, 7, 6, pattern="regular", jitter=0.15, seed=2))
    out = {}
    for name, mesh in (("flat", flat), ("curved", curved)):
        V = mesh.V_rest.copy()
        V[:, 1] += 0.02 * np.exp(-(V[:, 0] ** 2 + V[:, 2] ** 2) / 0.005)
        V = V * (1 + 0.05 * rng.standard_normal(3)) + 2e-3 * rng.standard_normal(V.shape)
        out[name] = (mesh, jnp.asarray(V.ravel()))
    return out


def _rel_err(H, ref):
    H, ref = np.asarray(H), np.asarray(ref)
    return np.linalg.norm(H - ref) / np.linalg.norm(ref)


@pytest.mark.parametrize("bending", [True, False])
def test_fast_element_hessians_equal_autodiff(cases, bending):
    """With pressure (without it: the next test)."""
    terms = Terms(bending=bending, pressure=True, gravity=True)
    for name, (mesh, x) in cases.items():
        params = shell_params(mesh, MAT, -900.0, 9.81)
        topo = topology(mesh)
        ref = element_hessians(x, params, topo, terms)
        fast = element_hessians_fast(x, params, topo, terms, tile=4, chunk=4)  # several chunks + padding
        assert fast.shape == ref.shape == (mesh.n_faces, 3 * terms.stencil_size, 3 * terms.stencil_size)
        assert np.all(np.isfinite(np.asarray(fast)))
        assert _rel_err(fast, ref) <= RTOL, (name, _rel_err(fast, ref))
        # each block on its own, boundary faces included
        per = np.linalg.norm(np.asarray(fast - ref), axis=(1, 2)) / np.linalg.norm(np.asarray(ref), axis=(1, 2))
        assert per.max() <= RTOL, (name, per.max())


def test_single_face_hessian_without_pressure_and_vmap(cases):
    """``face_hessian`` (one face, and vmapped) without pressure, with and without
    bending, a missing neighbour being an exact zero. Reference: the autodiff
    Hessian at p = 0, where the pressure term vanishes identically (so the
    programs compiled above are reused)."""
    mesh, x = cases["curved"]
    params = shell_params(mesh, MAT, 0.0, 9.81)
    topo = topology(mesh)
    rest = rest_geometry(topo, params.V_rest)
    nb = np.asarray(mesh.has_neighbor)
    inner, edge = int(np.argmax(nb.all(1))), int(np.argmax(nb.sum(1) == 1))
    for bending in (True, False):
        ref = np.asarray(element_hessians(x, params, topo, Terms(bending=bending, pressure=True, gravity=True)))
        terms = Terms(bending=bending, pressure=False, gravity=False)
        xe = element_positions(x, topo, terms)
        if bending:  # unbatched, an interior face and one with a boundary edge
            for f in (inner, edge):
                Hf = np.asarray(face_hessian(xe[f], topo.has_nb[f], jax.tree_util.tree_map(lambda a: a[f], rest),
                                             params, terms))
                assert Hf.shape == (18, 18) and _rel_err(Hf, ref[f]) <= RTOL
                for i in np.flatnonzero(~nb[f]):  # on a boundary edge the opposite slot carries nothing
                    sl = slice(9 + 3 * i, 12 + 3 * i)
                    assert np.all(Hf[sl, :] == 0.0) and np.all(Hf[:, sl] == 0.0)
            assert (~nb[edge]).any()
        else:  # vmapped
            faces = np.array([0, inner, mesh.n_faces - 1])
            sub = jax.tree_util.tree_map(lambda a: a[faces], rest)
            Hs = jax.vmap(face_hessian, (0, 0, 0, None, None))(xe[faces], topo.has_nb[faces], sub, params, terms)
            assert Hs.shape == (3, 9, 9) and _rel_err(Hs, ref[faces]) <= RTOL
    # the closed-form rest geometry agrees with the LU-based one
    for a, b in zip(rest_geometry_fast(topo, params.V_rest), rest):
        assert np.allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-13 * float(jnp.abs(b).max()))


@pytest.mark.parametrize("project", [False, True])
def test_packed_hessians_are_the_upper_triangles(cases, project):
    """``packed=True`` (what the Newton assembly uses) returns the upper triangles, row-major."""
    mesh, x = cases["curved"]
    params = shell_params(mesh, MAT, -900.0, 9.81)
    topo = topology(mesh)
    terms = Terms(bending=True, pressure=True, gravity=True)
    ref = element_hessians(x, params, topo, terms)
    if project:
        ref = jax.vmap(project_psd)(ref)
    packed = element_hessians_fast(x, params, topo, terms, project=project, packed=True, tile=4, chunk=4)
    iu = np.triu_indices(18)
    assert packed.shape == (mesh.n_faces, iu[0].size)
    assert _rel_err(packed, np.asarray(ref)[:, iu[0], iu[1]]) <= 1e-10


def test_projected_fast_hessians_equal_projected_autodiff(cases):
    """``project=True`` equals ``project_psd`` of the autodiff blocks (what
    ``element_hessians(project=True)`` computes)."""
    mesh, x = cases["curved"]
    params = shell_params(mesh, MAT, -900.0, 9.81)
    topo = topology(mesh)
    proj = jax.jit(jax.vmap(project_psd))
    terms = Terms(bending=False, pressure=True, gravity=True)
    fast = element_hessians_fast(x, params, topo, terms, project=True)
    assert _rel_err(fast, proj(element_hessians(x, params, topo, terms))) <= 1e-10
    w = np.linalg.eigvalsh(np.asarray(fast))
    assert w.min() >= -1e-9 * np.abs(w).max()
    terms = Terms(bending=True, pressure=True, gravity=True)
    raw = element_hessians_fast(x, params, topo, terms, tile=4, chunk=4)
    assert _rel_err(proj(raw), proj(element_hessians(x, params, topo, terms))) <= 1e-10
