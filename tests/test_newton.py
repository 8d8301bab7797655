"""Newton equilibrium: statuses, pinning, linear solvers, load continuation, failure paths."""
import numpy as np
import pytest

from flexmold_jax import (EquilibriumError, Material, Status, energy_gradient, energy_hessian, rectangle,
                          solve_equilibrium)

MAT = Material()


@pytest.fixture(scope="module")
def sheet():
    mesh = rectangle(0.2, 0.16, 11, 9)
    return mesh, mesh.boundary_vertex.copy()


@pytest.fixture(scope="module")
def dome(sheet):
    mesh, pinned = sheet
    return solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0)


def test_converged_solution_is_an_equilibrium(sheet, dome):
    mesh, pinned = sheet
    assert dome.converged and dome.status is Status.CONVERGED
    assert np.all(np.isfinite(dome.x))
    assert np.array_equal(dome.x[pinned], mesh.V_rest[pinned])
    g = np.asarray(energy_gradient(mesh, MAT, dome.x, -800.0)).reshape(-1, 3)
    assert np.abs(g[~pinned]).max() < 1e-9
    assert abs(np.abs(g[~pinned]).max() - dome.residual) <= 1e-12
    assert dome.x[:, 1].min() < -0.005  # suction on +y faces pulls the sheet down
    assert dome.residual_history[-1] == dome.residual and dome.iterations == len(dome.residual_history) - 1


@pytest.mark.parametrize("option", [dict(linear_solver="klu"), dict(linear_solver="scipy"), dict(linear_solver="cg"),
                                    dict(system="dirichlet")])
def test_linear_solvers_reach_the_same_equilibrium(sheet, dome, option):
    """Other factorisations, and the Dirichlet system (pinned rows kept as scaled identity rows)
    instead of the free block, reach the same state."""
    mesh, pinned = sheet
    sol = solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, **option)
    assert sol.converged, sol.summary()
    assert np.abs(sol.x - dome.x).max() < 1e-10


def test_energy_program_follows_the_mesh_size_and_both_reach_the_same_equilibrium(sheet, dome):
    """energy_program="auto" evaluates small meshes with the blocked program and meshes of at least
    FUSED_MIN_FACES faces with the fused one; forced either way, Newton reaches the same state
    (the two programs agree to round-off)."""
    from flexmold_jax.solve.newton import FUSED_MIN_FACES, NewtonOptions

    mesh, pinned = sheet
    big = rectangle(1.0, 1.0, 72, 72)
    assert mesh.n_faces < FUSED_MIN_FACES <= big.n_faces
    assert not NewtonOptions().fused(mesh) and NewtonOptions().fused(big)
    assert NewtonOptions(energy_program="fused").fused(mesh) and not NewtonOptions(energy_program="blocked").fused(big)
    sol = solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, energy_program="fused")
    assert sol.converged and np.abs(sol.x - dome.x).max() < 1e-12


@pytest.mark.parametrize("system", ["free", "dirichlet"])
def test_newton_system_is_the_exact_free_hessian(sheet, dome, system):
    """The matrix Newton factors (packed element blocks scattered into the system's upper triangle)
    against ``energy_hessian`` (the full pattern, assembled another way): free block equal; with
    ``system="dirichlet"`` the pinned rows carry no off-diagonal entries."""
    from flexmold_jax.energy.api import shell_params
    from flexmold_jax.energy.shell import terms_for
    from flexmold_jax.solve.newton import NewtonOptions, NewtonProblem

    mesh, pinned = sheet
    params = shell_params(mesh, MAT, -800.0, 9.81)
    prob = NewtonProblem(mesh, terms_for(params.material, -800.0, 9.81), np.repeat(pinned, 3),
                    NewtonOptions(system=system), params.V_rest)
    Ax, _ = prob.hessian(dome.x.reshape(-1), params, False)
    n = prob.sys.free.size
    A = np.zeros((n, n))
    np.add.at(A, (prob.sys.Ai, prob.sys.Aj), np.asarray(Ax))
    A = np.triu(A) + np.triu(A, 1).T
    H = energy_hessian(mesh, MAT, dome.x, -800.0).toarray()
    f = prob.free_pos
    assert n == (3 * mesh.n_vertices if system == "dirichlet" else f.size)
    np.testing.assert_allclose(A[np.ix_(f, f)], H[np.ix_(prob.free, prob.free)], rtol=0, atol=1e-12 * np.abs(H).max())
    rows = np.setdiff1d(np.arange(n), f)
    assert np.all(A[rows] - np.diag(np.diag(A))[rows] == 0) and np.all(np.diag(A)[rows] > 0)


def test_element_kernels_compile_once_for_every_mesh_and_pinned_set(monkeypatch):
    """The element kernels (Hessians, energy and gradient, rest geometry) are compiled for a block
    of faces, not for a mesh: after one solve, a mesh of another size and new pinned sets (contact
    events, with either system) compile only the small gather and scatter programs."""
    import flexmold_jax.energy.blocked as eb
    import flexmold_jax.energy.element_hessian as eh

    where = {"hessian": (eh, "_element_block_jit"), "energy": (eb, "_kernel"), "rest": (eb, "_rest_kernel")}
    kernels = {k: getattr(mod, name) for k, (mod, name) in where.items()}
    calls = {k: [] for k in where}
    for k, (mod, name) in where.items():
        monkeypatch.setattr(mod, name, lambda *a, _f=kernels[k], _c=calls[k], **kw: _c.append(1) or _f(*a, **kw))
    first = rectangle(0.2, 0.16, 12, 7)
    solve_equilibrium(first, MAT, first.V_rest, first.boundary_vertex, p=-800.0)
    compiled = lambda: {k: f._cache_size() for k, f in kernels.items()}  # noqa: E731
    before = compiled()
    assert all(calls.values()) and all(before.values())  # Newton evaluates through them
    mesh = rectangle(0.21, 0.17, 14, 9)  # another number of faces
    pinned = mesh.boundary_vertex
    for system in ("free", "dirichlet"):
        more = pinned.copy()
        more[np.argmin(np.linalg.norm(mesh.V_rest, axis=1))] = True  # pin the centre too
        for pins in (pinned, more):
            assert solve_equilibrium(mesh, MAT, mesh.V_rest, pins, p=-800.0, system=system).converged
    assert compiled() == before


def test_factor_reuse_reaches_the_same_equilibria_with_fewer_factorisations(sheet):
    """A load sequence with a contact-like event (the centre pinned where it is), solved with and
    without a carried factor (with the newly pinned DOFs held exactly in its chord steps, or
    dropped from them): the same equilibria, fewer factorisations, some chord steps."""
    from flexmold_jax.energy.api import shell_params
    from flexmold_jax.energy.shell import terms_for
    from flexmold_jax.solve import FactorReuse, NewtonOptions, newton_solve
    import sparsax

    mesh, pinned = sheet
    centre = np.argmin(np.linalg.norm(mesh.V_rest, axis=1))
    opts = NewtonOptions(ramp="none", system="dirichlet")
    runs = {}
    for name, reuse in (("plain", None), ("reuse", FactorReuse(pin_exactly=True)), ("loose", FactorReuse()),
                        ("lax", FactorReuse(contraction=0.9, pin_exactly=True))):
        # sparsax keeps recent numeric factors by value: a run would otherwise find the factors of
        # the same first Hessians that the run before it made, and count no factorisation for them
        sparsax.clear_cache()
        x, pin, sols = mesh.V_rest.reshape(-1), pinned.copy(), []
        for k, p in enumerate((-400.0, -450.0, -500.0, -550.0, -600.0)):
            if k == 3:
                pin[centre] = True
            sol = newton_solve(mesh, shell_params(mesh, MAT, p, 9.81), terms_for(MAT, p, 9.81), x, pin, opts, reuse)
            assert sol.converged, sol.status
            x = sol.x.reshape(-1)
            sols.append(sol)
        runs[name] = sols
    for a, *others in zip(runs["plain"], runs["reuse"], runs["loose"], runs["lax"]):
        assert all(np.abs(a.x - b.x).max() < 1e-10 for b in others)
    count = lambda key, run: sum(s.stats[key] for s in runs[run])  # noqa: E731
    assert count("factorizations", "reuse") < count("factorizations", "plain")
    assert count("reused", "reuse") > 0 and count("reused", "plain") == 0
    # the centre's 3 DOFs, pinned after the carried factor was made, are held exactly by 3 more solves
    assert count("pinned_solves", "reuse") == 3 and count("pinned_solves", "loose") == 0
    # ... and the chord step after the event stays good: a factorisation fewer (5 against 6)
    assert count("factorizations", "reuse") < count("factorizations", "loose")
    # a laxer contraction keeps the factor through slower chord steps: no more factorisations and
    # more chord steps (measured 5 and 33 against 5 and 31)
    assert count("factorizations", "lax") <= count("factorizations", "reuse")
    assert count("reused", "lax") > count("reused", "reuse")


def test_solve_pinned_equals_the_solve_of_the_restricted_system():
    """x = A^-1 b with some DOFs held at zero, from solves with the whole of A (capacitance
    form), against a dense solve of A restricted to the other DOFs."""
    from flexmold_jax.solve.linear import solve_pinned

    rng = np.random.default_rng(0)
    M = rng.normal(size=(40, 40))
    A = M @ M.T + 40 * np.eye(40)
    b = rng.normal(size=40)
    rows = np.array([3, 7, 8, 21, 39])
    keep = np.setdiff1d(np.arange(40), rows)
    expected = np.zeros(40)
    expected[keep] = np.linalg.solve(A[np.ix_(keep, keep)], b[keep])
    solve = lambda B: np.linalg.solve(A, B)  # noqa: E731
    x = solve_pinned(solve, b, rows)
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    E = np.zeros((40, rows.size))
    E[rows, np.arange(rows.size)] = 1.0
    np.testing.assert_allclose(solve_pinned(solve, b + 5 * E.sum(1), rows, Y=solve(E)), expected,
                               atol=1e-12 * np.abs(expected).max())  # b on the held rows does not matter
    assert not np.allclose(solve(b)[keep], expected[keep], atol=1e-3)  # the unrestricted solve differs


def test_ramped_and_unramped_solves_agree(sheet, dome):
    mesh, pinned = sheet
    sol = solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, ramp=4)
    assert sol.converged and len(sol.load_steps) == 4
    np.testing.assert_allclose(sol.load_steps, [-200.0, -400.0, -600.0, -800.0])
    assert np.abs(sol.x - dome.x).max() < 1e-10


def test_projected_hessian_option_converges_to_the_same_state(sheet, dome):
    mesh, pinned = sheet
    sol = solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, hessian="projected", max_iter=200)
    assert sol.converged
    assert np.abs(sol.x - dome.x).max() < 1e-10


def test_indefinite_start_uses_fallbacks_and_converges(sheet):
    # Compressed start: the boundary pushed inward by 3 % buckles the interior
    # (an indefinite Hessian at the flat state).
    mesh, pinned = sheet
    V0 = mesh.V_rest * np.array([0.97, 1.0, 0.97])
    V0[~pinned] = mesh.V_rest[~pinned]
    sol = solve_equilibrium(mesh, MAT, V0, pinned, p=-300.0, g=9.81)
    assert sol.converged, sol.summary()
    assert sol.stats["projected"] + sol.stats["shifted"] > 0
    g = np.asarray(energy_gradient(mesh, MAT, sol.x, -300.0)).reshape(-1, 3)
    assert np.abs(g[~pinned]).max() < 1e-9


def test_unconverged_solve_is_never_silent(sheet):
    mesh, pinned = sheet
    with pytest.warns(RuntimeWarning, match="MAX_ITERATIONS"):
        sol = solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, max_iter=1, ramp="none")
    assert not sol.converged and sol.status is Status.MAX_ITERATIONS
    assert np.all(np.isfinite(sol.x)) and sol.residual > 1e-9
    with pytest.raises(EquilibriumError, match="MAX_ITERATIONS"):
        solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, max_iter=1, ramp="none", throw=True)


@pytest.mark.parametrize("bad, match", [
    (dict(tol=-1.0), "tol"), (dict(ramp=0), "ramp"), (dict(linear_solver="magic"), "linear_solver"),
    (dict(hessian="approx"), "hessian"), (dict(system="full"), "system"), (dict(energy_program="jit"), "energy_program"),
])
def test_bad_options_are_rejected(sheet, bad, match):
    mesh, pinned = sheet
    with pytest.raises(ValueError, match=match):
        solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, **bad)


def test_bad_inputs_are_rejected(sheet):
    mesh, pinned = sheet
    V = mesh.V_rest.copy()
    V[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        solve_equilibrium(mesh, MAT, V, pinned)
    with pytest.raises(ValueError, match="shape"):
        solve_equilibrium(mesh, MAT, mesh.V_rest[:-1], pinned)
    with pytest.raises(ValueError, match="pinned"):
        solve_equilibrium(mesh, MAT, mesh.V_rest, pinned[:-1])
    with pytest.raises(ValueError, match="Material.h"):
        Material(h=-1e-3)
    with pytest.raises(ValueError, match="Material.nu"):
        Material(nu=0.7)


def test_membrane_only_ablation_is_close_but_distinct(sheet, dome):
    # h / L = 0.015: bending is a small (few %) correction to a membrane-dominated state
    mesh, pinned = sheet
    sol = solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p=-800.0, bending=False)
    assert sol.converged
    g = np.asarray(energy_gradient(mesh, MAT, sol.x, -800.0, bending=False)).reshape(-1, 3)
    assert np.abs(g[~pinned]).max() < 1e-9
    diff = np.abs(sol.x - dome.x).max()
    assert 1e-7 < diff < 0.05 * np.abs(dome.x[:, 1]).max()
