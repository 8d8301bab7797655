"""Energy, gradient and rest geometry: one fused program per mesh against blocks of faces.

    python benchmarks/blocked_energy.py [--reps 15]

For three machine meshes (the default scene's graded mesh and two others, built in this
order in one process), times the first call (compilation included) and the fastest of
``--reps`` warm calls of Newton's energy evaluations, fused (``total_energy`` jitted as one
program per mesh) and in blocks (``flexmold_jax.energy.blocked``, what Newton uses: kernels
compiled once for every mesh), and checks that they agree.
The first mesh pays for compiling the block kernels; the later ones show what a new mesh costs.
Writes benchmarks/results/blocked_energy.json.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from flexmold_jax.energy import shell_params, terms_for, topology
from flexmold_jax.energy.blocked import energy_and_gradient_blocked, energy_blocked, rest_geometry_blocked
from flexmold_jax.energy.shell import rest_geometry, total_energy
from flexmold_jax.machine import MembraneConfig, default_scene
from flexmold_jax.output import write_json

OUT = Path(__file__).resolve().parent / "results" / "blocked_energy.json"
MESHES = ((0.01, 0.002), (0.02, None), (0.015, 0.002))  # (edge, band_edge), m; coarse 30 mm


def _first(f):
    t = time.perf_counter()
    out = jax.block_until_ready(f())
    return time.perf_counter() - t, out


def _best(f, reps):
    runs = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f())
        runs.append(time.perf_counter() - t)
    return min(runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=15)
    args = ap.parse_args()
    fused = dict(rest=jax.jit(rest_geometry), energy=jax.jit(total_energy, static_argnames="terms"),
                 energy_grad=jax.jit(jax.value_and_grad(total_energy), static_argnames="terms"))
    blocked = dict(rest=rest_geometry_blocked, energy=energy_blocked, energy_grad=energy_and_gradient_blocked)
    rows = []
    for edge, band in MESHES:
        mesh = default_scene(membrane=MembraneConfig(edge=edge, coarse_edge=0.03, band_edge=band)).mesh
        x = jnp.asarray((mesh.V_rest + 1e-3 * np.random.default_rng(0).standard_normal(mesh.V_rest.shape)).ravel())
        params = shell_params(mesh, default_scene().material_model, -900.0, 9.81)
        terms, topo = terms_for(params.material, -900.0, 9.81, True), topology(mesh)
        row = dict(edge_m=edge, band_edge_m=band, n_faces=mesh.n_faces)
        outs = {}
        for name, fns in (("fused", fused), ("blocked", blocked)):
            t_rest, rest = _first(lambda: fns["rest"](topo, params.V_rest))
            calls = dict(energy=lambda: fns["energy"](x, params, topo, terms, rest),
                         energy_grad=lambda: fns["energy_grad"](x, params, topo, terms, rest))
            row[f"{name}_first_s"] = dict(rest=t_rest, **{k: _first(f)[0] for k, f in calls.items()})
            row[f"{name}_warm_ms"] = {k: 1e3 * _best(f, args.reps) for k, f in calls.items()}
            outs[name] = calls["energy_grad"]()
        (E0, g0), (E1, g1) = outs["fused"], outs["blocked"]
        row["energy_rel_diff"] = abs(float(E1 - E0)) / abs(float(E0))
        row["gradient_max_rel_diff"] = float(jnp.abs(g1 - g0).max() / jnp.abs(g0).max())
        rows.append(row)
        print(f"{mesh.n_faces:6d} faces: first call (rest, energy, energy+gradient) fused "
              + ", ".join(f"{v:.2f}" for v in row["fused_first_s"].values()) + " s, blocked "
              + ", ".join(f"{v:.2f}" for v in row["blocked_first_s"].values()) + " s; warm energy+gradient "
              f"{row['fused_warm_ms']['energy_grad']:.1f} / {row['blocked_warm_ms']['energy_grad']:.1f} ms; "
              f"gradient difference {row['gradient_max_rel_diff']:.1e}", flush=True)
    write_json(OUT, dict(meshes=rows, reps=args.reps))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
