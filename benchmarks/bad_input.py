"""What a bad input costs through the real ``flexmold`` command: seconds, peak memory, the line it prints.

    python benchmarks/bad_input.py [--warm] [--out benchmarks/results/bad_input.json]

Each case (infinite and absurd sizes, a file or a file's child as ``--out``, damaged and foreign
checkpoints, positive pressures, typos and wrong types, a folder, a binary or an empty file as the
config, a bad environment variable, meshes that are no panel, a dome to design) runs as its own
process, from a fresh empty compilation cache unless ``--warm`` (so the times include every
compilation the refusal needs), alone on the machine. Recorded per case: the exit code, the wall
time, the peak resident memory of the process (``wait4``), the last line on standard error, and
whether anything was written where the case named its output. ``flexmold panels --check`` on a
panel the machine cannot make is a report, not an error: it exits 1 and names the problem in its
table (recorded as its last line). Writes the records (CASES stands for the cases' temporary folder)
and the slowest and largest case to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import meshio
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "experiments" / "configs"
TIMEOUT_S = 120.0


def _sheet(path: Path, height, half=0.1, n=15, fin=False, collapse=False):
    """A triangulated square sheet y = height(x, z) of side 2 half (m), written as a PLY; ``fin`` adds a
    triangle on an inner edge (three triangles share it), ``collapse`` puts every vertex on a line."""
    u = np.linspace(-half, half, n)
    X, Z = np.meshgrid(u, u, indexing="ij")
    P = np.stack([X.ravel(), height(X.ravel(), Z.ravel()), Z.ravel()], 1)
    T = [[i * n + j, i * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
    T += [[i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
    T = np.array(T)
    if fin:
        a, b = T[100][:2]
        P = np.vstack([P, (P[a] + P[b]) / 2 + [0.0, 0.05, 0.0]])
        T = np.vstack([T, [[a, b, len(P) - 1]]])
    if collapse:
        P[:, 1:] = 0.0
    meshio.write(path, meshio.Mesh(P, [("triangle", T.astype(np.int32))]))
    return path


def _checkpoints(work: Path):
    """Three output folders with a bad checkpoint.npz each: truncated, of another schema, random bytes."""
    for name in ("truncated", "foreign", "random"):
        (work / name).mkdir()
    np.savez(work / "truncated" / "checkpoint.npz", meta=json.dumps({"schema": "flexmold_jax.checkpoint/1"}),
             x=np.zeros((100, 3)))
    data = (work / "truncated" / "checkpoint.npz").read_bytes()
    (work / "truncated" / "checkpoint.npz").write_bytes(data[: len(data) // 2])
    np.savez(work / "foreign" / "checkpoint.npz", meta=json.dumps({"round": 0}))
    (work / "random" / "checkpoint.npz").write_bytes(np.random.default_rng(0).bytes(5000))


def cases(work: Path) -> list[tuple[str, list[str], Path | None]]:
    """(name, flexmold arguments, the output path the case names or None), files made under ``work``."""
    def toml(name, text):
        (work / name).write_text(text)
        return str(work / name)

    bowl, dome = (lambda x, z: 2 * (x**2 + z**2)), (lambda x, z: -2 * (x**2 + z**2))
    _sheet(work / "dome.ply", dome)
    _sheet(work / "plane.ply", lambda x, z: 0 * x)
    _sheet(work / "tiny.ply", bowl, half=0.0005)
    _sheet(work / "fin.ply", bowl, fin=True)
    _sheet(work / "zero.ply", bowl, collapse=True)
    _checkpoints(work)
    (work / "FILE").write_text("x\n")
    (work / "full").mkdir()
    (work / "full" / "metrics.json").write_text("{}\n")
    (work / "binary.toml").write_bytes(np.random.default_rng(1).bytes(2000))
    design = toml("d.toml", '[panel]\nname = "TP1"\n')
    scene, default = str(CONFIGS / "square_scene.toml"), str(CONFIGS / "default.toml")
    out = work / "out"
    return [
        ("width_inf", ["simulate", toml("w.toml", 'pressure = -800.0\n[square]\nheight = 0.05\n[membrane]\n'
                                        'width = inf\n')], out),
        ("design_width_inf", ["design", toml("dw.toml", '[panel]\nname = "TP1"\n[machine.membrane]\n'
                                             'width = inf\n')], out),
        ("inflate_inf", ["simulate", toml("inf.toml", '[square]\n[schedule]\ninflate_pressure = inf\n'
                                          'max_inflate_pressure = inf\n')], out),
        ("edge_inf", ["simulate", "--edge", "inf"], out),
        ("edge_0.1mm", ["simulate", "--edge", "0.0001"], out),
        ("scene_edge_0.1mm", ["simulate", toml("edge.toml", '[square]\n[membrane]\nedge = 0.0001\n')], out),
        ("width_10m", ["simulate", toml("ten.toml", '[square]\n[membrane]\nwidth = 10.0\n')], out),
        ("out_is_a_file", ["simulate", scene], work / "FILE"),
        ("out_under_a_file", ["design", default], work / "FILE" / "sub"),
        ("out_not_empty", ["design", default], work / "full"),
        ("checkpoint_truncated", ["design", design, "--resume"], work / "truncated"),
        ("checkpoint_foreign", ["design", design, "--resume"], work / "foreign"),
        ("checkpoint_random", ["design", design, "--resume"], work / "random"),
        ("pressure_200", ["simulate", "--pressure", "200"], out),
        ("pressure_800", ["simulate", scene, "--pressure", "800"], out),
        ("key_typo", ["simulate", toml("hight.toml", '[square]\nhight = 0.05\n')], out),
        ("height_string", ["simulate", toml("hs.toml", '[square]\nheight = "0.05"\n')], out),
        ("height_nan", ["simulate", toml("hn.toml", '[square]\nheight = nan\n')], out),
        ("config_is_a_folder", ["simulate", str(work / "full")], out),
        ("config_binary", ["simulate", str(work / "binary.toml")], out),
        ("config_empty", ["simulate", toml("empty.toml", "")], out),
        ("blas_threads_abc", ["--help"], None),
        ("workers_huge", ["facade", str(CONFIGS / "facade.toml"), "--workers", "1000000000"], out),
        ("max_steps_negative", ["design", default, "--max-steps", "-1"], out),
        ("check_dome", ["panels", "--check", str(work / "dome.ply")], None),
        ("check_plane", ["panels", "--check", str(work / "plane.ply")], None),
        ("check_1mm_panel", ["panels", "--check", str(work / "tiny.ply")], None),
        ("check_fin", ["panels", "--check", str(work / "fin.ply")], None),
        ("check_zero_area", ["panels", "--check", str(work / "zero.ply")], None),
        ("design_dome", ["design", toml("ddome.toml", f'[panel]\nfile = "{work / "dome.ply"}"\n'
                                        '[machine.membrane]\nedge = 0.02\ncoarse_edge = 0.04\nband_edge = 0.004\n'),
                         "--quiet"], out),
    ]


def run_case(name: str, argv: list[str], out: Path | None, cache: Path | None) -> dict:
    """One case as its own ``flexmold`` process: exit code, wall s, peak RSS MB, last error line, written."""
    env = dict(os.environ)
    if name == "blas_threads_abc":
        env["FLEXMOLD_BLAS_THREADS"] = "abc"
    if cache is not None:
        env["FLEXMOLD_JAX_CACHE"] = str(cache)
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
    existed = out is not None and out.exists()
    before = sorted(p.name for p in out.iterdir()) if existed and out.is_dir() else None
    args = [sys.executable, "-m", "flexmold_jax.cli", *argv, *(["--out", str(out)] if out else [])]
    with tempfile.TemporaryFile("w+") as out_file, tempfile.TemporaryFile("w+") as err_file:
        t = time.perf_counter()
        proc = subprocess.Popen(args, env=env, stdout=out_file, stderr=err_file, text=True)
        code, rusage = _wait(proc.pid, t + TIMEOUT_S)
        seconds = time.perf_counter() - t
        out_file.seek(0), err_file.seek(0)
        report, err = out_file.read(), err_file.read()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if code == 1:  # a check's report: the table row that names the problem
        lines = [ln.rsplit("| no: ", 1)[-1].rstrip(" |") for ln in report.splitlines() if "| no: " in ln]
    if out is None or not (out.exists() or existed):
        written = False
    else:
        written = (not existed) or (out.is_dir() and sorted(p.name for p in out.iterdir()) != before)
    return dict(name=name, command="flexmold " + " ".join(argv + (["--out", out.name] if out else [])),
                exit=code, seconds=round(seconds, 2), peak_rss_mb=round(rusage.ru_maxrss / 1024.0, 1),
                stderr_lines=len(lines), last_line=lines[-1] if lines else "", traceback="Traceback" in err,
                written=written,
                timed_out=code == -9)


def _wait(pid: int, deadline: float):
    """(exit code, rusage) of the child ``pid`` (``wait4``: its own peak RSS), killed at ``deadline`` (-9)."""
    while True:
        done, status, rusage = os.wait4(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status), rusage
        if time.perf_counter() > deadline:
            os.kill(pid, 9)
            _, status, rusage = os.wait4(pid, 0)
            return os.waitstatus_to_exitcode(status), rusage
        time.sleep(0.01)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm", action="store_true", help="share one compilation cache (filled by a first pass)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bad_input.json")
    args = ap.parse_args()
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) / "cases"
        work.mkdir()
        shared = Path(tmp) / "cache"
        for name, argv, out in cases(work):
            cache = shared if args.warm else Path(tmp) / f"cache_{name}"
            if args.warm:  # fill the shared cache with this case's programs first
                run_case(name, argv, out, cache)
            rec = run_case(name, argv, out, cache)
            for key in ("command", "last_line"):  # paths as the reader can place them
                rec[key] = rec[key].replace(str(work), "CASES").replace(f"{ROOT}/", "")
            if out == work / "out" and out.exists():
                shutil.rmtree(out)
            records.append(rec)
            print(f"{name:22s} exit={rec['exit']} {rec['seconds']:5.2f} s {rec['peak_rss_mb']:6.0f} MB"
                  f"{'  WRITTEN' if rec['written'] else ''}  {rec['last_line'][:90]}", flush=True)
    slowest = max(records, key=lambda r: r["seconds"])
    largest = max(records, key=lambda r: r["peak_rss_mb"])
    summary = dict(cache="warm (shared, filled)" if args.warm else "cold (a fresh empty one per case)",
                   cases=len(records), slowest=dict(name=slowest["name"], seconds=slowest["seconds"]),
                   largest=dict(name=largest["name"], peak_rss_mb=largest["peak_rss_mb"]),
                   refused_in_one_line=[r["name"] for r in records if r["exit"] == 2 and r["stderr_lines"] == 1
                                        and r["last_line"].startswith("flexmold: error: ") and not r["traceback"]],
                   reported=[r["name"] for r in records if r["exit"] == 1 and not r["traceback"]],
                   nothing_written=not any(r["written"] for r in records), records=records)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    print(f"slowest {slowest['name']} {slowest['seconds']} s, largest {largest['name']} "
          f"{largest['peak_rss_mb']} MB -> {args.out}")


if __name__ == "__main__":
    main()
