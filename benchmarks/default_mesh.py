"""The default mesh's cost beside the parallel-row strips it replaced, side by side in one process.

    python benchmarks/default_mesh.py [--repeats 2] [--out benchmarks/results/default_mesh.json]

Deflates ``default_scene()`` (-1000 Pa) on two meshes in turn, ``--repeats`` times each, in one
process: the library default (``MembraneConfig()``: staggered 1.5 mm rows in a 6 mm core, graded
beyond, 7.5 mm along; penetration limit band_edge^2 / (2R); the edge test from 0.1 mm deep) and
parallel strips of 2 x 10 mm rows with the edge test at any depth and a 0.3 mm penetration limit.
The first run of each mesh compiles (the persistent cache off); the later ones are warm, as a
design's deflations are. Records wall time, load steps, contacts and vertices per run.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from flexmold_jax.machine import deflate, default_scene
from flexmold_jax.output import write_json

ROOT = Path(__file__).resolve().parents[1]


def scenes():
    """{name: scene}: the library default, and the parallel 2 x 10 mm strips."""
    default = default_scene()
    parallel = dataclasses.replace(
        default, membrane=dataclasses.replace(default.membrane, band_edge=0.002, band_along=0.01, band_core=None,
                                              band_stagger=1),
        schedule=dataclasses.replace(default.schedule, max_penetration=3e-4),
        contact=dataclasses.replace(default.contact, edge_depth=0.0))
    return {"default": default, "parallel 2 x 10 mm": parallel}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "default_mesh.json")
    args = ap.parse_args()
    runs = {name: [] for name in scenes()}
    for _ in range(args.repeats):
        for name, scene in scenes().items():
            t = time.perf_counter()
            res = deflate(scene)
            seconds = time.perf_counter() - t
            runs[name].append(dict(seconds=seconds, steps=len(res.steps), contacts=int(res.contact.sum()),
                                   n_vertices=scene.mesh.n_vertices))
            print(f"{name}: {scene.mesh.n_vertices} vertices, {seconds:.1f} s, {len(res.steps)} steps", flush=True)
    summary = {name: dict(n_vertices=r[0]["n_vertices"], first_s=r[0]["seconds"],
                          warm_s=float(np.median([x["seconds"] for x in r[1:]])) if len(r) > 1 else None)
               for name, r in runs.items()}
    write_json(args.out, dict(scene="default_scene()", runs=runs, summary=summary))
    print(summary)


if __name__ == "__main__":
    main()
