"""The ``flexmold`` command line and the experiment configs (fast: the design loop is stubbed)."""
from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import meshio
import numpy as np
import pytest

from flexmold_jax import cli, experiment, facade
from flexmold_jax.config import ConfigError
from flexmold_jax.design import DesignOptions
from flexmold_jax.machine.scene import MachineScene, MembraneConfig

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "experiments" / "configs").glob("*.toml"))
SUBCOMMANDS = ("simulate", "design", "facade", "panels", "bench", "serve")


def run_cli(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_user_error(code, err, *fragments):
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("flexmold: error: "), err
    assert "Traceback" not in err
    for f in fragments:
        assert f in lines[0], (f, err)


# -- help ------------------------------------------------------------------------------------------

def _console():
    exe = shutil.which("flexmold")
    return [exe] if exe else [sys.executable, "-m", "flexmold_jax.cli"]


def test_console_script_help_and_one_line_error(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    r = subprocess.run(_console() + ["--help"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in SUBCOMMANDS:
        assert name in r.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text('[panel]\nname = "TP1"\n[machine]\npresure = -900.0\n')
    r = subprocess.run(_console() + ["design", str(bad)], capture_output=True, text=True, env=env, timeout=120)
    assert_user_error(r.returncode, r.stderr, "bad.toml.machine", "presure")


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_subcommand_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--out" in out and "example" in out and f"flexmold {name}" in out


def test_missing_subcommand_and_bad_option_are_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        cli.main(["design", "x.toml", "--max-steps", "many"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert all(ln.startswith("flexmold: error: ") for ln in err.strip().splitlines()) and "Traceback" not in err


# -- panels ----------------------------------------------------------------------------------------

def test_panels_json(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "panels", "--json", "--out", tmp_path)
    assert code == 0
    rows = {r["name"]: r for r in json.loads(out)}
    paper = {"TP1": (2.72, 4.89), "TP2": (4.33, 20.71), "TP3": (-12.12, -0.80), "TP4": (-3.78, 3.76)}
    for name, (lo, hi) in paper.items():
        assert rows[name]["K_min"] == pytest.approx(lo, abs=0.01)
        assert rows[name]["K_max"] == pytest.approx(hi, abs=0.01)
        assert rows[name]["gauss_image_area"] > 0
    assert {f"P{k}" for k in range(1, 10)} <= set(rows)
    assert (tmp_path / "panels.json").is_file() and "| TP1 |" in (tmp_path / "panels.md").read_text()


def test_panels_unknown_name(capsys):
    code, _, err = run_cli(capsys, "panels", "TP9")
    assert_user_error(code, err, "TP9")


# -- configs ---------------------------------------------------------------------------------------

def test_shipped_configs_exist():
    names = {p.stem for p in CONFIGS}
    assert {"tp1", "tp2", "tp3", "tp4", "facade", "default", "ablation_no_smoothing", "ablation_no_icp",
            "ablation_membrane_only", "square_scene"} <= names


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_config_parses(path):
    from flexmold_jax.config import read_toml
    kind = experiment.config_kind(read_toml(path))
    if kind == "facade":
        cfg = experiment.load_facade_config(path)
        assert cfg.panels == experiment.facade_panel_names()
    elif kind == "scene":
        from flexmold_jax.config import load_scene
        load_scene(path)
        return
    else:
        cfg = experiment.load_design_config(path)
        assert cfg.panel.name in experiment.panels.names()
    assert isinstance(cfg.design, DesignOptions)
    assert isinstance(cfg.machine, MachineScene) and cfg.machine.supports == ()  # the design makes them
    m = cfg.machine.membrane
    if path.stem in ("tp1", "tp2", "tp3", "tp4", "facade") or path.stem.startswith("ablation"):
        d = MembraneConfig()  # the shipped configs run at the default resolution (TP2: wider strips of 2 mm rows)
        assert (m.edge, m.coarse_edge, m.fine_half_size) == (d.edge, d.coarse_edge, d.fine_half_size)
        assert m.band_edge == (0.002 if path.stem == "tp2" else d.band_edge)
    if path.stem.startswith("tp"):
        assert cfg.panel.name == path.stem.upper()
    if path.stem == "default":
        assert m.edge >= 0.02 and m.coarse_edge >= 0.04 and m.band_edge >= 2 * MembraneConfig().band_edge \
                and cfg.design.max_steps <= 8  # the quick demo: coarser than the default everywhere
    if path.stem == "ablation_no_smoothing":
        assert cfg.design.smoothing == 0
    if path.stem == "ablation_no_icp":
        assert cfg.design.icp is False
    if path.stem == "ablation_membrane_only":
        assert cfg.machine.bending is False
    if path.stem in ("tp1", "tp3"):  # the recommended settings are the library's defaults
        assert cfg.design == DesignOptions() and cfg.machine == MachineScene()
    if path.stem == "tp4":  # ... but for the board height, which the config gives (the search's result)
        assert cfg.design == DesignOptions(h0=0.125) and cfg.machine == MachineScene()


def test_a_config_naming_only_the_panel_starts_where_the_python_defaults_start(tmp_path):
    """`flexmold design` with a config that names only the panel and `design_mold(panel,
    default_scene())` begin from the same machine: after the Weingarten initialisation the two
    scenes (supports, mesh bands, material, schedule, contact, pressure) are equal."""
    from flexmold_jax import default_scene, panels
    from flexmold_jax.design import initial_design

    p = tmp_path / "tp1.toml"
    p.write_text('[panel]\nname = "TP1"\n')
    cfg = experiment.load_design_config(p)
    panel = panels.get("TP1")
    from_config = initial_design(panel, cfg.scene(), cfg.design)[0]
    from_python = initial_design(panel, default_scene())[0]
    assert from_config == from_python


def test_the_machine_table_is_read_into_a_machine_scene(tmp_path):
    """[machine] holds MachineScene's own fields, nested tables included, but the supports and the panel
    region, which the design makes."""
    from flexmold_jax.machine.scene import Schedule

    p = tmp_path / "m.toml"
    p.write_text('[panel]\nname = "TP1"\n[machine]\npressure = -900.0\nbending = false\nbox_depth = 0.25\n'
                 '[machine.schedule]\nstep = 100.0\n[machine.membrane]\nedge = 0.02\n')
    cfg = experiment.load_design_config(p)
    assert cfg.machine == MachineScene(pressure=-900.0, bending=False, box_depth=0.25, schedule=Schedule(step=100.0),
                                       membrane=MembraneConfig(edge=0.02))
    assert {f.name for f in dataclasses.fields(MachineScene)} - {"supports", "panel_half_size"} <= \
        set(experiment.config_record(cfg)["machine"])
    for key, value in (("panel_half_size", "[0.1, 0.1]"), ("supports", "[]")):
        p.write_text(f'[panel]\nname = "TP1"\n[machine]\n{key} = {value}\n')
        with pytest.raises(ConfigError, match=f"m.toml.machine.*{key}.*the design makes"):
            experiment.load_design_config(p)


def test_design_options_follow_design_options_fields(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text('[panel]\nname = "TP3"\n[design]\nh0 = 0.04\np_bounds = [-2500, -300]\n'
                 'trust_radius = 0.001\n[design.ablation]\nicp_dofs = "full"\n[design.weingarten]\nmax_iter = 7\nn_ctrl = [9, 9]\n[machine]\nbending = false\n'
                 '[machine.membrane]\nedge = 0.02\n[out]\nfigures = false\n')
    cfg = experiment.load_design_config(p)
    assert cfg.design.h0 == 0.04 and cfg.design.p_bounds == (-2500.0, -300.0) and cfg.design.ablation.icp_dofs == "full"
    assert cfg.design.weingarten.max_iter == 7 and cfg.design.weingarten.n_ctrl == (9, 9)
    assert cfg.design.trust_radius == 0.001
    assert cfg.machine.bending is False and cfg.out.figures is False


BAD = {
    "unknown_top_key": ('[panel]\nname = "TP1"\n[machin]\npressure = -900.0\n', ["bad.toml", "machin"]),
    "unknown_nested_key": ('[panel]\nname = "TP1"\n[machine.membrane]\nedg = 0.01\n', ["bad.toml.machine.membrane", "edg"]),
    "unknown_design_key": ('[panel]\nname = "TP1"\n[design]\nmax_step = 3\n', ["bad.toml.design", "max_step"]),
    "unknown_weingarten_key": ('[panel]\nname = "TP1"\n[design.weingarten]\nfoo = 1\n', ["bad.toml.design.weingarten", "foo"]),
    "bad_value": ('[panel]\nname = "TP1"\n[machine.membrane]\nedge = -0.01\n', ["bad.toml.machine.membrane", "edge"]),
    "bad_type": ('[panel]\nname = "TP1"\n[design]\nmax_steps = "ten"\n', ["bad.toml.design.max_steps", "integer"]),
    "bad_design_value": ('[panel]\nname = "TP1"\n[design]\nsmoothing = -1.0\n', ["bad.toml.design", "smoothing"]),
    "bad_trust_radius": ('[panel]\nname = "TP1"\n[design]\ntrust_radius = -0.001\n', ["bad.toml.design", "trust_radius"]),
    "bad_h0": ('[panel]\nname = "TP1"\n[design]\nh0 = "high"\n', ["bad.toml.design.h0", "eq7"]),
    "bad_pressure": ('[panel]\nname = "TP1"\n[machine]\npressure = 500.0\n', ["bad.toml.machine", "pressure"]),
    "unknown_panel": ('[panel]\nname = "TP9"\n', ["bad.toml.panel", "TP9"]),
    "name_and_file": ('[panel]\nname = "TP1"\nfile = "x.obj"\n', ["bad.toml.panel", "exactly one"]),
    "no_panel": ('[design]\nmax_steps = 3\n', ["panel"]),
    "missing_panel_file": ('[panel]\nfile = "nope.obj"\n', ["bad.toml.panel.file", "nope.obj"]),
    "invalid_toml": ('[panel\nname = "TP1"\n', ["invalid TOML"]),
    "facade_config": ('panels = ["P1"]\n', ["facade config", "flexmold facade"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_design_config(case, tmp_path, capsys):
    text, fragments = BAD[case]
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError):
        experiment.load_design_config(p)
    code, _, err = run_cli(capsys, "design", p, "--out", tmp_path / "out")
    assert_user_error(code, err, *fragments)


def test_missing_config_and_unreadable_panel_file(tmp_path, capsys):
    code, _, err = run_cli(capsys, "design", tmp_path / "missing.toml")
    assert_user_error(code, err, "not found", "missing.toml")
    code, _, err = run_cli(capsys, "facade", tmp_path / "missing.toml")
    assert_user_error(code, err, "not found")
    code, _, err = run_cli(capsys, "simulate", tmp_path / "missing.toml")
    assert_user_error(code, err, "not found")
    (tmp_path / "garbage.obj").write_text("this is not a mesh\n")
    p = tmp_path / "bad.toml"
    p.write_text('[panel]\nfile = "garbage.obj"\n')  # relative to the config file
    code, _, err = run_cli(capsys, "design", p, "--out", tmp_path / "out")
    assert_user_error(code, err, "garbage.obj")


@pytest.mark.parametrize("text,fragments", [
    ('panels = ["P1", "Q7"]\n', ["Q7"]),
    ('workers = 0\n', ["workers"]),
    ('panels = ["P1"]\n[design]\nicp = "yes"\n', ["bad.toml.design.icp"]),
    ('panels = ["P1"]\ncolour = 1\n', ["colour"]),
])
def test_bad_facade_config(text, fragments, tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    code, _, err = run_cli(capsys, "facade", p, "--out", tmp_path / "out")
    assert_user_error(code, err, *fragments)


# -- design wiring (design_mold and write_design stubbed) -------------------------------------------

def _metrics(mae):
    axis = {"mae_mm": mae / 3, "mape_pct": 0.01, "max_mm": 2 * mae, "rmax_pct": 0.1}
    return {"mae_mm": mae, "mape_pct": 0.1, "max_mm": 4 * mae, "rmax_pct": 1.0, "rms_mm": mae,
            "boundary_mae_mm": 2 * mae, "x": axis, "y": dict(axis, mae_mm=mae), "z": axis,
            "diagonal_mm": 300.0, "bbox_mm": [205.0, 20.0, 205.0]}


def _stub_design(panel, calls):
    return types.SimpleNamespace(
        metrics={"initial": _metrics(1.0), "optimized": _metrics(0.4), "verification": _metrics(0.5)},
        p_star=-812.5, h0=0.05, h0_eq7=0.3, h0_search=(), R=np.eye(3), t=np.zeros(3), timings={"total": 0.01},
        history=({"D": 2.0}, {"D": 1.0}), curves=[np.zeros((3, 3))] * 4, panel=panel, rounds=({}, {}),
        chosen_round=1, verification=None, verification_pose=None,
        scene=types.SimpleNamespace(membrane=types.SimpleNamespace(band_lines=()), panel_half_size=(0.1, 0.1)))


@pytest.fixture
def stub_design(monkeypatch):
    calls = []

    def design_mold(panel, scene, options=None, *, checkpoint=None, resume=False):
        calls.append(dict(panel=panel, scene=scene, options=options, checkpoint=checkpoint, resume=resume))
        return _stub_design(panel, calls)

    def write_design(design, out_dir, *, figures=True):
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps({"schema": "stub", **design.metrics, "p_star_pa": design.p_star,
                                                      "steps": 1}))
        calls[-1]["figures"] = figures
        return {"metrics.json": out / "metrics.json"}

    monkeypatch.setattr(experiment, "design_mold", design_mold)
    monkeypatch.setattr(experiment, "write_design", write_design)
    return calls


def test_design_passes_config_through(stub_design, tmp_path, capsys):
    p = tmp_path / "tp2.toml"
    p.write_text('[panel]\nname = "TP2"\n[machine]\npressure = -900.0\nbending = false\n'
                 '[machine.membrane]\nedge = 0.02\ncoarse_edge = 0.04\n[design]\nsmoothing = 0.0\nmax_steps = 30\n')
    out = tmp_path / "out"
    code, stdout, err = run_cli(capsys, "design", p, "--out", out, "--max-steps", "3", "--no-figures", "--quiet")
    assert code == 0, err
    (call,) = stub_design
    assert call["panel"].name == "TP2"
    scene = call["scene"]
    assert scene.membrane.edge == 0.02 and scene.membrane.coarse_edge == 0.04
    assert scene.pressure == -900.0 and scene.bending is False
    assert call["options"].max_steps == 3 and call["options"].smoothing == 0.0 and call["options"].progress is False
    assert call["checkpoint"] == out / "checkpoint.npz" and call["resume"] is False and call["figures"] is False
    run = json.loads((out / "run.json").read_text())
    assert run["panel"] == "TP2" and run["p_star_pa"] == -812.5 and run["config"]["design"]["max_steps"] == 3
    assert run["metrics"]["verification"]["mae_mm"] == 0.5
    assert "p* = -812.5 Pa" in stdout and "MAE 0.400" in stdout

    code, stdout, err = run_cli(capsys, "design", p, "--out", out, "--resume", "--quiet")
    assert code == 0, err
    assert stub_design[-1]["resume"] is True and stub_design[-1]["options"].max_steps == 30


def test_design_runtime_failure_is_exit_1(monkeypatch, tmp_path, capsys):
    from flexmold_jax.machine.deflate import DeflationError

    def fail(panel, scene, options=None, *, checkpoint=None, resume=False):
        raise DeflationError("supports not cleared at 20000 Pa")
    monkeypatch.setattr(experiment, "design_mold", fail)
    p = tmp_path / "d.toml"
    p.write_text('[panel]\nname = "TP1"\n')
    code, _, err = run_cli(capsys, "design", p, "--out", tmp_path / "out", "--quiet")
    assert code == 1 and "DeflationError" in err and "Traceback" not in err


def test_facade_in_threads(stub_design, tmp_path, capsys):
    """LocalCluster(processes=False) (--threads): the stubs live in this process; processes=True is
    the default for real runs but too slow to start here."""
    p = tmp_path / "facade.toml"
    p.write_text('workers = 3\n[machine.membrane]\nedge = 0.02\n[design]\nmax_steps = 5\n[seams]\npasses = 0\n')
    out = tmp_path / "facade"
    code, stdout, err = run_cli(capsys, "facade", p, "--out", out, "--workers", "1", "--threads",
                                "--panels", "P5", "P8", "--quiet", "--no-figures")
    assert code == 0, err
    assert sorted(c["panel"].name for c in stub_design) == ["P5", "P8"]
    assert all(c["options"].max_steps == 5 and c["scene"].membrane.edge == 0.02 for c in stub_design)
    record = json.loads((out / "facade.json").read_text())
    assert record["workers"] == 1 and record["wall_s"] > 0 and record["n_failed"] == 0
    assert [r["panel"] for r in record["panels"]] == ["P5", "P8"]
    assert record["panels"][0]["metrics"]["optimized"]["mae_mm"] == 0.4
    assert (out / "P5" / "metrics.json").is_file() and (out / "P8" / "run.json").is_file()
    md = (out / "facade.md").read_text()
    assert "| P8 | 1.000 | 4.000 | 0.400 | 1.600 | 0.500 | 2.000 | - | -812.5 | 50.0 | 2 | 1 |" in md and "workers: 1" in md


def test_facade_task_failure_is_reported(tmp_path):
    def task(config, out_dir, figures, work):
        if config.panel.name == "P2":
            raise RuntimeError("boom")
        return dict(panel=config.panel.name, seconds=0.1, p_star_pa=-700.0, steps=2,
                    metrics={"optimized": _metrics(0.3), "verification": None})

    cfg = experiment.FacadeConfig(panels=("P1", "P2"))
    record = facade.run_facade(cfg, tmp_path, workers=1, processes=False, task=task, progress=False)
    assert record["n_failed"] == 1
    assert "boom" in record["panels"][1]["error"]
    assert "failed: RuntimeError: boom" in (tmp_path / "facade.md").read_text()


# -- simulate ---------------------------------------------------------------------------------------

def test_simulate_scene_config(monkeypatch, tmp_path, capsys):
    import flexmold_jax.machine as machine

    seen = {}

    def fake_deflate(scene, p=None, sensor=None, target=None, *, progress=False):
        seen.update(scene=scene, p=p)
        n = scene.mesh.n_vertices
        curve = -np.ones(n, dtype=int)
        curve[:4] = np.arange(4)
        sol = types.SimpleNamespace(status=types.SimpleNamespace(name="CONVERGED"), converged=True)
        return types.SimpleNamespace(x=scene.mesh.V_rest.copy(), pinned=curve >= 0, contact_curve=curve,
                                     contact=curve >= 0, pressure=-750.0, inflate_pressure=400.0, steps=(1, 2),
                                     timings={"total": 0.1}, solution=sol)

    monkeypatch.setattr(machine, "deflate", fake_deflate)
    p = tmp_path / "scene.toml"
    p.write_text("pressure = -750.0\n[square]\nhalf = 0.12\n[membrane]\nedge = 0.05\n")
    out = tmp_path / "out"
    code, stdout, err = run_cli(capsys, "simulate", p, "--out", out)
    assert code == 0, err
    assert seen["scene"].membrane.edge == 0.05 and seen["p"] is None
    for f in ("membrane.vtu", "membrane.ply", "summary.json"):
        assert (out / f).is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pressure_pa"] == -750.0 and summary["n_contact_vertices"] == 4

    p.write_text("pressure = -750.0\n[square]\nhalf = 0.12\n[membrane]\nwidht = 0.5\n")
    code, _, err = run_cli(capsys, "simulate", p, "--out", out)
    assert_user_error(code, err, "scene.toml.membrane", "widht")
    code, _, err = run_cli(capsys, "simulate", ROOT / "experiments" / "configs" / "default.toml")
    assert_user_error(code, err, "design config", "flexmold design")


def test_simulate_default_example(tmp_path, capsys):
    code, stdout, err = run_cli(capsys, "simulate", "--out", tmp_path, "--edge", "0.08")
    assert code == 0, err
    assert (tmp_path / "membrane.vtu").is_file() and json.loads((tmp_path / "summary.json").read_text())["converged"]
    code, _, err = run_cli(capsys, "simulate", "--edge", "-1")
    assert_user_error(code, err, "--edge")


def test_simulate_fills_the_compilation_cache_unless_told_not_to(tmp_path):
    """`flexmold simulate` stores its compiled programs in FLEXMOLD_JAX_CACHE, and a second run
    loads them and gives the same membrane to the last bit; `--no-compile-cache` stores none,
    and a JAX_COMPILATION_CACHE_DIR set by the caller is used instead."""
    def run(cache, *flags, jax_dir=None):
        env = dict(os.environ, JAX_PLATFORMS="cpu", FLEXMOLD_JAX_CACHE=str(cache))
        for k in ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"):
            env.pop(k, None)  # the suite's own cache (conftest), inherited
        if jax_dir is not None:
            env["JAX_COMPILATION_CACHE_DIR"] = str(jax_dir)
        out = tmp_path / "out"  # each run's membrane is read before the next run writes its own
        r = subprocess.run(_console() + list(flags) + ["simulate", "--out", str(out), "--edge", "0.08", "--force"],
                           capture_output=True, text=True, env=env, timeout=300)
        assert r.returncode == 0, r.stderr
        return meshio.read(out / "membrane.vtu").points, sorted(p.name for p in cache.glob("*")) if cache.exists() else []

    x1, first = run(tmp_path / "cache")
    x2, second = run(tmp_path / "cache")
    assert len(first) > 10 and second == first  # the second run compiled nothing new
    np.testing.assert_array_equal(x1, x2)
    _, none = run(tmp_path / "off", "--no-compile-cache")
    assert none == []
    _, unused = run(tmp_path / "unused", jax_dir=tmp_path / "callers")
    assert unused == [] and list((tmp_path / "callers").glob("*"))  # with JAX's own threshold (1 s)


def test_enable_compilation_cache_rejects_a_bad_threshold(tmp_path):
    from flexmold_jax import enable_compilation_cache

    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="min_compile_seconds"):
            enable_compilation_cache(tmp_path, min_compile_seconds=bad)


# -- reproduce_table1 --from-results -----------------------------------------------------------------

def test_reproduce_table1_from_results(tmp_path):
    spec = importlib.util.spec_from_file_location("reproduce_table1", ROOT / "experiments" / "reproduce_table1.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for panel in mod.PANELS:
        d = tmp_path / "res" / panel
        d.mkdir(parents=True)
        (d / "metrics.json").write_text(json.dumps({"optimized": _metrics(0.4), "verification": _metrics(0.5),
                                                    "p_star_pa": -800.0, "steps": 12}))
    assert mod.main(["--from-results", str(tmp_path / "res"), "--out", str(tmp_path / "t")]) == 0
    data = json.loads((tmp_path / "t" / "table1.json").read_text())
    tp2 = data["panels"]["TP2"]
    assert tp2["paper_simulated"]["total"]["mae_mm"] == 0.99 and tp2["paper_simulated"]["z"]["max_mm"] == 3.00
    assert tp2["optimized"]["z"]["mae_mm"] == 0.4  # paper z (vertical) = our y
    assert tp2["ratio_to_paper"]["optimized_mae"] == pytest.approx(0.4 / 0.99)
    md = (tmp_path / "t" / "table1.md").read_text()
    assert "| TP1 | paper, simulated | 0.41 mm (0.13%)" in md and "ours, verification" in md
    assert mod.main(["--from-results", str(tmp_path / "nothing"), "--out", str(tmp_path / "t")]) == 2


def test_design_overrides_parse_keys_and_toml_values():
    """``--design KEY=VALUE`` of experiments/reproduce_table1.py and benchmarks/panel_time.py."""
    d = DesignOptions()
    got = experiment.design_overrides(["trust_radius=0.002", "rounds=3", "h0=eq7", "p_bounds=[-2000, -300]"], d)
    assert got == dict(trust_radius=0.002, rounds=3, h0="eq7", p_bounds=(-2000, -300))
    DesignOptions(**got)  # valid options
    for bad in ("trust_radiu=1", "rounds"):
        with pytest.raises(ValueError, match="KEY=VALUE"):
            experiment.design_overrides([bad], d)


def test_panels_check_reports_library_panels_and_files(capsys, tmp_path):
    mesh = tmp_path / "bowl.ply"
    u = np.linspace(-0.1, 0.1, 15)
    X, Z = np.meshgrid(u, u, indexing="ij")
    P = np.stack([X.ravel(), 2.0 * (X.ravel() ** 2 + Z.ravel() ** 2), Z.ravel()], 1)  # a paraboloid, K > 0
    tri = [[i * 15 + j, i * 15 + j + 1, (i + 1) * 15 + j] for i in range(14) for j in range(14)]
    meshio.write(mesh, meshio.Mesh(P, [("triangle", np.array(tri, dtype=np.int32))]))
    code, out, _ = run_cli(capsys, "panels", "--check", "P5", mesh, "--json", "--out", tmp_path / "checks")
    assert code == 0
    rows = {r["name"]: r for r in json.loads(out)}
    assert set(rows) == {"P5", "bowl"} and all(r["fits"] for r in rows.values())
    assert rows["bowl"]["K_min"] > 0 and not rows["bowl"]["mixed_sign"]
    assert "| bowl |" in (tmp_path / "checks" / "checks.md").read_text()


def test_panels_check_missing_file(capsys, tmp_path):
    code, _, err = run_cli(capsys, "panels", "--check", tmp_path / "nowhere.ply")
    assert_user_error(code, err, "nowhere.ply")
