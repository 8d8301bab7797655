"""Stability stress test of ``solve_equilibrium`` and of the input validation.

    python experiments/stress.py --out DIR [--slice small|full]

**Sweep.** A clamped square sheet (0.2 x 0.2 m, boundary pinned, gravity 9.81 m/s^2, rho = 1190
kg/m^3) under suction, over pressure p in [-100, -5000] Pa, Young's modulus E in [0.1, 10] MPa,
thickness h in [1, 5] mm, edge length 2-20 mm, the mesh patterns ``regular``, ``alternating`` and
``jittered`` (regular with interior nodes moved by up to 30 % of the spacing), and ``sliver`` meshes
(regular, with a few interior nodes moved to within a fraction ``thinness`` of the opposite
diagonal, so those faces are nearly degenerate). Every run calls ``solve_equilibrium`` (default
options: Newton, CHOLMOD, ``ramp="auto"``, tol = 1e-9 N) and records its status, iterations, load
steps, residual, wall time and whether the positions are finite. The solver's contract is checked
on every run (:func:`contract_violations`):

* positions finite, residual finite (never NaN in the table);
* ``status`` is a :class:`flexmold_jax.Status`; a run that reports ``CONVERGED`` has
  residual < tol, both as reported and as recomputed here from ``fj.energy_gradient``;
* a run that did not converge names its status and issued a ``RuntimeWarning`` (never silent);
* ``solve_equilibrium`` returned rather than raised.

Non-converged runs are not errors of this script: they are listed as named failures. Contract
violations are: the tables are written first, then the script fails with an ``AssertionError``.

**Bad input.** NaN coordinates, negative thickness, nu outside (-1, 0.5], a non-manifold mesh, a
flipped face, NaN start positions and unreadable target files (``fj.load_panel`` on garbage) must
each raise a clear exception of the expected type with a message and write nothing (each runs in
an empty scratch folder, which must still be empty afterwards; the output folder must be
unchanged too). Their type and message go into the same tables.

Outputs in DIR: ``stress.json`` (every record) and ``stress.md`` (converged runs, named failures,
bad-input results). The wall time of the first run on each mesh size and pattern includes JIT
compilation (``compiled``, "+jit" in the table; a run that first takes a new solver path, e.g. the
first ramped one, compiles too). ``--slice small`` is the six 11 x 11 cases ``tests/test_stress.py``
runs (~25 s cold, ~6 s with the JIT cache); ``--slice full`` is 58 runs, ~45 min on a shared 2-core
machine, dominated by the soft-load runs on the 2 mm (101 x 101) meshes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import flexmold_jax as fj

TOL = 1e-9  # N, inf-norm of the free gradient (solve_equilibrium's default)
SHEET = 0.2  # m, side of the square sheet
RHO, G = 1190.0, 9.81

BASE = dict(p=-1000.0, E=1.2e6, h=3e-3)  # the paper's silicone under -1 kPa
SOFT = dict(p=-5000.0, E=0.1e6, h=1e-3)  # largest deflection in the box
STIFF = dict(p=-100.0, E=10e6, h=5e-3)  # smallest deflection in the box


@dataclass(frozen=True)
class Case:
    """One stress run: load, material and mesh (nu = 0.5 throughout)."""

    name: str
    p: float  # Pa
    E: float  # Pa
    h: float  # m
    edge: float = 0.01  # m
    pattern: str = "regular"  # regular | alternating | jittered | sliver
    thinness: float = 1e-3  # sliver faces' area relative to a regular face (pattern "sliver")
    nu: float = 0.5


def _case(tag, load, **mesh) -> Case:
    return Case(tag, **load, **mesh)


def small_cases() -> list[Case]:
    """A handful of cases on 11 x 11 meshes (20 mm edge): the CI slice."""
    e = 0.02
    return [
        _case("regular/base", BASE, edge=e),
        _case("alternating/base", BASE, edge=e, pattern="alternating"),
        _case("jittered/soft", SOFT, edge=e, pattern="jittered"),
        _case("sliver-1e-4/base", BASE, edge=e, pattern="sliver", thinness=1e-4),
        _case("regular/soft", SOFT, edge=e),
        _case("regular/stiff", STIFF, edge=e),
    ]


def full_cases() -> list[Case]:
    """The whole sweep (about 60 runs, meshes up to 101 x 101)."""
    cases = []
    for p in (-100.0, -1000.0, -5000.0):  # A: load x material at 10 mm, regular
        for E in (0.1e6, 1.2e6, 10e6):
            for h in (1e-3, 3e-3, 5e-3):
                cases.append(Case(f"material/p{-p:g}/E{E / 1e6:g}MPa/h{h * 1e3:g}mm", p, E, h))
    for edge in (0.02, 0.01, 0.005, 0.002):  # B: mesh resolution x pattern, base and soft loads
        for pattern in ("regular", "alternating", "jittered"):
            for tag, load in (("base", BASE), ("soft", SOFT)):
                if not (edge == 0.01 and pattern == "regular"):  # those two are in A
                    cases.append(_case(f"mesh/{pattern}/{edge * 1e3:g}mm/{tag}", load, edge=edge, pattern=pattern))
    for thin in (1e-2, 1e-4, 1e-6):  # C: slivers
        for tag, load in (("base", BASE), ("soft", SOFT), ("stiff", STIFF)):
            cases.append(_case(f"sliver/{thin:g}/10mm/{tag}", load, edge=0.01, pattern="sliver", thinness=thin))
    return cases


# -- meshes -------------------------------------------------------------------------------------------

def sliver_rectangle(width, depth, edge, thinness=1e-3, count=4) -> fj.Mesh:
    """A regular rectangle with ``count`` nearly degenerate faces.

    Interior grid node (I, J) is moved to ``M + thinness (P - M)``, P its grid position and M the
    midpoint of nodes (I-1, J) and (I, J+1): the face (I-1, J), (I, J+1), (I, J) then has
    ``thinness`` times its regular area, while the node stays inside its (convex) star, so every
    face keeps its +y orientation (checked).
    """
    base = fj.rectangle_by_edge(width, depth, edge, pattern="regular")
    nx = int(round(np.ptp(base.V_rest[:, 0]) / edge)) + 1
    nz = base.n_vertices // nx
    if nx < 5 or nz < 5:
        raise fj.MeshError(f"sliver mesh needs at least 5 x 5 nodes, found {nx} x {nz}")
    V = base.V_rest.copy()
    spots = np.linspace(0.25, 0.75, count)
    for k, s in enumerate(spots):
        I = int(round(s * (nx - 1)))
        J = int(round(spots[(k + count // 2) % count] * (nz - 1)))
        I, J = min(max(I, 2), nx - 3), min(max(J, 1), nz - 3)
        P, a, b = V[I * nz + J], V[(I - 1) * nz + J], V[I * nz + J + 1]
        M = 0.5 * (a + b)
        V[I * nz + J] = M + thinness * (P - M)
    mesh = fj.Mesh.from_arrays(V, base.F)
    ny = np.cross(V[mesh.F[:, 1]] - V[mesh.F[:, 0]], V[mesh.F[:, 2]] - V[mesh.F[:, 0]])[:, 1]
    if not np.all(ny > 0):
        raise fj.MeshError("sliver construction flipped a face")
    return mesh


_MESHES: dict = {}


def case_mesh(case: Case) -> fj.Mesh:
    """The case's mesh (memoised, so runs on one mesh share its caches)."""
    key = (case.edge, case.pattern, case.thinness if case.pattern == "sliver" else None)
    if key not in _MESHES:
        if case.pattern == "sliver":
            mesh = sliver_rectangle(SHEET, SHEET, case.edge, case.thinness)
        elif case.pattern == "jittered":
            mesh = fj.rectangle_by_edge(SHEET, SHEET, case.edge, pattern="regular", jitter=0.3, seed=0)
        else:
            mesh = fj.rectangle_by_edge(SHEET, SHEET, case.edge, pattern=case.pattern)
        _MESHES[key] = mesh
    return _MESHES[key]


def min_quality(mesh: fj.Mesh) -> float:
    """Smallest face quality 4 sqrt(3) A / sum(l^2) (1 for equilateral, 0 for degenerate)."""
    V, F = mesh.V_rest, mesh.F
    A = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    l2 = sum(np.sum((V[F[:, (i + 1) % 3]] - V[F[:, i]]) ** 2, axis=1) for i in range(3))
    return float(np.min(4 * np.sqrt(3) * A / l2))


# -- one run ------------------------------------------------------------------------------------------

_COMPILED: set = set()


def _finite_or_none(v):
    v = float(v)
    return v if np.isfinite(v) else None


def run_case(case: Case, tol: float = TOL) -> dict:
    """Solve one case and return its record (see :func:`contract_violations`)."""
    mesh = case_mesh(case)
    shape_key = (mesh.n_vertices, case.pattern == "alternating")
    first = shape_key not in _COMPILED
    _COMPILED.add(shape_key)
    rec = dict(asdict(case), n_vertices=mesh.n_vertices, n_faces=mesh.n_faces, min_quality=min_quality(mesh),
               compiled=first)
    mat = fj.Material(E=case.E, nu=case.nu, h=case.h, rho=RHO)
    pinned = mesh.boundary_vertex
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            sol = fj.solve_equilibrium(mesh, mat, mesh.V_rest, pinned, case.p, G, tol=tol)
        except Exception as err:  # the contract says: return a status, do not raise
            rec.update(wall_s=time.perf_counter() - t0, status=f"RAISED {type(err).__name__}",
                       status_message=" ".join(str(err).split()), converged=False, finite=None)
            return rec
    rec["wall_s"] = time.perf_counter() - t0
    x = np.asarray(sol.x, dtype=np.float64)
    finite = bool(np.all(np.isfinite(x)))
    warned = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    status = sol.status
    rec.update(status=status.name if isinstance(status, fj.Status) else repr(status),
               status_message=status.message if isinstance(status, fj.Status) else "",
               status_is_enum=isinstance(status, fj.Status), converged=bool(sol.converged),
               iterations=int(sol.iterations), load_steps=len(sol.load_steps),
               bisections=int(sol.stats.get("bisections", 0)),
               projected=int(sol.stats.get("projected", 0)), shifted=int(sol.stats.get("shifted", 0)),
               lu_fallbacks=int(sol.stats.get("lu_fallbacks", 0)),
               residual=_finite_or_none(sol.residual), residual_finite=bool(np.isfinite(sol.residual)),
               finite=finite, warned=bool(warned), warning=warned[0] if warned else None)
    if finite:
        free = ~np.repeat(pinned, 3)
        grad = np.asarray(fj.energy_gradient(mesh, mat, x, case.p, G))
        rec["residual_recomputed"] = _finite_or_none(np.max(np.abs(grad[free])))
        rec["max_sag_mm"] = float(-(x[:, 1] - mesh.V_rest[:, 1]).min() * 1e3)
        rec["max_pin_move_m"] = float(np.max(np.abs(x[pinned] - mesh.V_rest[pinned])))
    return rec


def contract_violations(rec: dict, tol: float = TOL) -> list[str]:
    """What is wrong with a record, from the solver's contract ([] when nothing)."""
    bad = []
    if rec["status"].startswith("RAISED"):
        return [f"solve_equilibrium raised instead of returning a status: {rec['status']}: {rec['status_message']}"]
    if not rec["status_is_enum"]:
        bad.append(f"status is not a flexmold_jax.Status: {rec['status']}")
    if not rec["finite"]:
        bad.append("non-finite positions")
    if not rec["residual_finite"]:
        bad.append("non-finite residual")
    if rec["converged"]:
        if rec["status"] != "CONVERGED":
            bad.append(f"converged flag with status {rec['status']}")
        if not (rec["residual"] is not None and rec["residual"] < tol):
            bad.append(f"reports CONVERGED with residual {rec['residual']} >= tol {tol}")
        r2 = rec.get("residual_recomputed")
        if not (r2 is not None and r2 < tol):
            bad.append(f"reports CONVERGED but the recomputed residual is {r2} >= tol {tol}")
    else:
        if rec["status"] == "CONVERGED" or not rec["status"]:
            bad.append("not converged but no failure named")
        if not rec["warned"]:
            bad.append(f"silent failure: {rec['status']} issued no RuntimeWarning")
    if rec.get("max_pin_move_m", 0.0) != 0.0:
        bad.append(f"pinned vertices moved by {rec['max_pin_move_m']:.3e} m")
    return bad


# -- bad input ----------------------------------------------------------------------------------------

GARBAGE = bytes(range(256)) * 3  # not text, not a zip, not a mesh


def _grid(n=5):
    return fj.rectangle(0.1, 0.1, n, n)


def _nan_coordinates():
    m = _grid()
    V = m.V_rest.copy()
    V[7, 1] = np.nan
    return fj.Mesh.from_arrays(V, m.F)


def _nan_start():
    m = _grid()
    V = m.V_rest.copy()
    V[12, 1] = np.nan
    return fj.solve_equilibrium(m, fj.Material(), V, m.boundary_vertex, -1000.0, G)


def _non_manifold():
    m = _grid()
    F = m.F
    a, b = F[0, 0], F[0, 1]  # a third face on the edge (a, b), with a new vertex
    V = np.vstack([m.V_rest, [[0.0, 0.05, 0.0]]])
    return fj.Mesh.from_arrays(V, np.vstack([F, [[b, a, m.n_vertices]]]))


def _flipped_face():
    m = _grid()
    F = m.F.copy()
    F[len(F) // 2] = F[len(F) // 2][::-1]
    return fj.Mesh.from_arrays(m.V_rest, F)


def _load_garbage(suffix):
    def run():
        path = Path(f"target{suffix}")
        path.write_bytes(GARBAGE)
        return fj.load_panel(path)
    return run


def bad_input_cases() -> list[tuple[str, object, type]]:
    """(name, callable, expected exception type) of every bad-input check."""
    return [
        ("NaN coordinates (Mesh.from_arrays)", _nan_coordinates, fj.MeshError),
        ("NaN start positions (solve_equilibrium)", _nan_start, ValueError),
        ("negative thickness h = -3 mm", lambda: fj.Material(E=1.2e6, nu=0.5, h=-3e-3, rho=RHO), ValueError),
        ("zero thickness h = 0", lambda: fj.Material(E=1.2e6, nu=0.5, h=0.0, rho=RHO), ValueError),
        ("nu = 0.6 (> 0.5)", lambda: fj.Material(E=1.2e6, nu=0.6, h=3e-3, rho=RHO), ValueError),
        ("nu = -1 (not > -1)", lambda: fj.Material(E=1.2e6, nu=-1.0, h=3e-3, rho=RHO), ValueError),
        ("nu = NaN", lambda: fj.Material(E=1.2e6, nu=float("nan"), h=3e-3, rho=RHO), ValueError),
        ("non-manifold edge (3 faces)", _non_manifold, fj.MeshError),
        ("flipped face", _flipped_face, fj.MeshError),
        ("load_panel: garbage .json", _load_garbage(".json"), ValueError),
        ("load_panel: garbage .npz", _load_garbage(".npz"), ValueError),
        ("load_panel: garbage .obj", _load_garbage(".obj"), ValueError),
        ("load_panel: garbage .ply", _load_garbage(".ply"), ValueError),
        ("load_panel: missing file", lambda: fj.load_panel("no_such_target.json"), FileNotFoundError),
    ]


def _listing(folder: Path) -> set:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")} if folder.is_dir() else set()


def run_bad_input(name, fn, expected, out: Path | None = None) -> dict:
    """Run one bad-input check in an empty scratch folder; the record says what happened.

    ``ok`` is True when ``fn`` raised an instance of ``expected`` with a non-empty message and
    neither the scratch folder (beyond a garbage input file the check wrote itself) nor ``out``
    gained a file.
    """
    before_out = _listing(out) if out is not None else set()
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="stress_bad_") as tmp:
        os.chdir(tmp)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fn()
            raised, message = None, ""
        except Exception as err:
            raised, message = err, " ".join(str(err).split())
        finally:
            os.chdir(cwd)
        written = sorted(p for p in _listing(Path(tmp)) if not p.startswith("target."))
    written += sorted(_listing(out) - before_out) if out is not None else []
    ok = isinstance(raised, expected) and bool(message) and not written
    return dict(case=name, expected=expected.__name__,
                raised=type(raised).__name__ if raised is not None else None,
                message=message, wrote=written, ok=ok)


# -- tables -------------------------------------------------------------------------------------------

def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def markdown(runs: list[dict], bad: list[dict], tol: float = TOL) -> str:
    conv = [r for r in runs if r["converged"]]
    fail = [r for r in runs if not r["converged"]]
    lines = [f"# Stress test: {len(conv)} of {len(runs)} runs converged (tol {tol:g} N)", ""]
    head = ("| case | mesh | n | p [Pa] | E [MPa] | h [mm] | status | iters | load steps | residual [N] "
            "| wall [s] | sag [mm] |")
    lines += ["## Converged", "", head, "|" + "---|" * 12]
    for r in conv:
        lines.append(f"| {r['name']} | {r['pattern']} {r['edge'] * 1e3:g} mm | {r['n_vertices']} | {r['p']:g} "
                     f"| {r['E'] / 1e6:g} | {r['h'] * 1e3:g} | {r['status']} | {r.get('iterations', '-')} "
                     f"| {r.get('load_steps', '-')} | {_fmt(r.get('residual'), '.1e')} "
                     f"| {r['wall_s']:.2f}{' (+jit)' if r['compiled'] else ''} | {_fmt(r.get('max_sag_mm'), '.2f')} |")
    lines += ["", "## Named failures (not converged)", ""]
    if not fail:
        lines.append("none")
    else:
        lines += ["| case | mesh | n | p [Pa] | E [MPa] | h [mm] | status | iters | residual [N] | finite x "
                  "| hint |", "|" + "---|" * 11]
        for r in fail:
            lines.append(f"| {r['name']} | {r['pattern']} {r['edge'] * 1e3:g} mm | {r['n_vertices']} | {r['p']:g} "
                         f"| {r['E'] / 1e6:g} | {r['h'] * 1e3:g} | **{r['status']}** | {r.get('iterations', '-')} "
                         f"| {_fmt(r.get('residual'), '.1e')} | {r['finite']} | {r['status_message']} |")
    viol = [(r["name"], v) for r in runs for v in r["violations"]]
    lines += ["", "## Contract violations", ""]
    lines += [f"* {n}: {v}" for n, v in viol] if viol else ["none"]
    if bad:
        lines += ["", "## Bad input", "", "| input | expected | raised | message | wrote | ok |", "|" + "---|" * 6]
        for b in bad:
            msg = b["message"].replace("|", "\\|")
            lines.append(f"| {b['case']} | {b['expected']} | {b['raised']} | {msg} | {b['wrote'] or 'nothing'} "
                         f"| {'yes' if b['ok'] else '**NO**'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path, help="output folder (stress.json, stress.md)")
    ap.add_argument("--slice", choices=("small", "full"), default="full")
    ap.add_argument("--tol", type=float, default=TOL)
    args = ap.parse_args(argv)
    cases = small_cases() if args.slice == "small" else full_cases()
    args.out.mkdir(parents=True, exist_ok=True)

    bad = []
    for name, fn, expected in bad_input_cases():
        b = run_bad_input(name, fn, expected, args.out)
        bad.append(b)
        print(f"[bad input] {name:42s} {'ok ' if b['ok'] else 'BAD'} {b['raised']}: {b['message'][:90]}")

    runs = []
    t_all = time.perf_counter()
    for i, case in enumerate(cases):
        rec = run_case(case, args.tol)
        rec["violations"] = contract_violations(rec, args.tol)
        runs.append(rec)
        print(f"[{i + 1:3d}/{len(cases)}] {case.name:34s} n={rec['n_vertices']:6d} {rec['status']:20s} "
              f"it={rec.get('iterations', '-')!s:>3} steps={rec.get('load_steps', '-')!s:>2} "
              f"res={_fmt(rec.get('residual'), '.1e'):>8} {rec['wall_s']:7.2f} s"
              + (f"  VIOLATION: {'; '.join(rec['violations'])}" if rec["violations"] else ""), flush=True)

    summary = dict(slice=args.slice, tol=args.tol, sheet_m=SHEET, rho=RHO, g=G, n_runs=len(runs),
                   n_converged=sum(r["converged"] for r in runs),
                   failures={r["name"]: r["status"] for r in runs if not r["converged"]},
                   n_violations=sum(len(r["violations"]) for r in runs),
                   n_bad_input_ok=sum(b["ok"] for b in bad), n_bad_input=len(bad),
                   wall_s=time.perf_counter() - t_all)
    (args.out / "stress.json").write_text(json.dumps(dict(summary=summary, runs=runs, bad_input=bad), indent=1,
                                                     allow_nan=False))
    (args.out / "stress.md").write_text(markdown(runs, bad, args.tol))
    print(f"{summary['n_converged']}/{summary['n_runs']} converged; failures: {summary['failures'] or 'none'}; "
          f"bad input {summary['n_bad_input_ok']}/{summary['n_bad_input']} ok; wrote {args.out}/stress.json, stress.md")
    problems = [f"{r['name']}: {v}" for r in runs for v in r["violations"]]
    problems += [f"bad input {b['case']}: expected {b['expected']}, raised {b['raised']}, wrote {b['wrote']}"
                 for b in bad if not b["ok"]]
    assert not problems, "solver contract violated:\n  " + "\n  ".join(problems)
    return 0


if __name__ == "__main__":
    sys.exit(main())
