"""Bad input costs a second: every config value and option is checked before any work starts.

Each refusal is one line ``flexmold: error: ...`` naming what is wrong, exit code 2, no traceback
and nothing written, well inside a few seconds. The cases are the ones a new user runs into
(infinite sizes, a file where the output folder should be, damaged checkpoints, positive
pressures, typos, folders and binary files as configs, meshes that are no panel); a
property-based test then fills every field of the scene, machine, design and facade tables with
NaN, infinities, values outside the field's declared range and values of the wrong type.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import time
import types
import typing
from pathlib import Path

import meshio
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from flexmold_jax import cli, experiment
from flexmold_jax.config import MAX_VERTICES, ConfigError, check_mesh_size, load_scene
from flexmold_jax.design import DesignOptions
from flexmold_jax.machine.scene import MachineScene, MembraneConfig, SquareBoards, Support
from flexmold_jax.ranges import field_ranges

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "experiments" / "configs" / "square_scene.toml"
LIMIT_S = 5.0  # the longest a refusal may take


def refused(capsys, argv, *fragments, out=None):
    """Run ``flexmold argv`` in this process; assert a prompt one-line refusal naming ``fragments``, and
    that ``out`` (a folder that did not exist) was not made. Returns (the line, seconds)."""
    t = time.perf_counter()
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    seconds = time.perf_counter() - t
    _, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("flexmold: error: "), err
    assert "Traceback" not in err
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    assert seconds < LIMIT_S, (argv, seconds)
    if out is not None:
        assert not Path(out).exists(), f"{out} was written"
    return lines[0], seconds


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


DESIGN = '[panel]\nname = "TP1"\n'


# -- the cases ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, text, fragments", [
    ("width_inf", 'pressure = -800.0\n[square]\nheight = 0.05\n[membrane]\nwidth = inf\n',
     ["s.toml.membrane.width", "(0, 5] m", "inf"]),
    ("inflate_inf", '[square]\n[schedule]\ninflate_pressure = inf\nmax_inflate_pressure = inf\n',
     ["s.toml.schedule.inflate_pressure", "inf"]),
    ("hight", '[square]\nhight = 0.05\n', ["s.toml.square", "unknown key", "hight"]),
    ("height_string", '[square]\nheight = "0.05"\n', ["s.toml.square.height", "expected a number", "'0.05'"]),
    ("height_nan", '[square]\nheight = nan\n', ["s.toml.square.height", "[-5, 5] m", "nan"]),
    ("positive_pressure", 'pressure = 200.0\n[square]\n', ["s.toml.pressure", "[-100000, 0) Pa"]),
    ("empty", '', ["s.toml", "supports"]),
    ("edge_tiny", '[square]\n[membrane]\nedge = 0.0001\n', ["s.toml.membrane", "vertices", "--max-vertices"]),
])
def test_bad_scene_values_are_refused_before_meshing(name, text, fragments, tmp_path, capsys):
    refused(capsys, ["simulate", write(tmp_path / "s.toml", text), "--out", tmp_path / "out"], *fragments,
            out=tmp_path / "out")


@pytest.mark.parametrize("option, value, fragment", [
    ("--edge", "inf", "(0, 1] m"), ("--edge", "nan", "nan"), ("--edge", "-0.01", "-0.01"),
    ("--edge", "0.5", "quarter"), ("--edge", "0.0001", "vertices"),
    ("--pressure", "200", "[-100000, 0) Pa"), ("--pressure", "800", "800"), ("--pressure", "-inf", "inf"),
])
def test_bad_simulate_options(option, value, fragment, tmp_path, capsys):
    refused(capsys, ["simulate", f"{option}={value}", "--out", tmp_path / "out"], option, fragment,
            out=tmp_path / "out")
    refused(capsys, ["simulate", SCENE, f"{option}={value}", "--out", tmp_path / "out"], option, fragment,
            out=tmp_path / "out")


def test_design_and_facade_configs_refuse_infinite_sizes(tmp_path, capsys):
    cfg = write(tmp_path / "d.toml", DESIGN + "[machine.membrane]\nwidth = inf\n")
    refused(capsys, ["design", cfg, "--out", tmp_path / "out"], "d.toml.machine.membrane.width", out=tmp_path / "out")
    cfg = write(tmp_path / "f.toml", 'panels = ["P1"]\n[machine.membrane]\nedge = 0.0002\n')
    refused(capsys, ["facade", cfg, "--out", tmp_path / "out"], "f.toml.machine.membrane", "vertices",
            out=tmp_path / "out")
    for value in ("-1", "10000000"):
        refused(capsys, ["design", write(tmp_path / "ok.toml", DESIGN), f"--max-steps={value}", "--out",
                         tmp_path / "out"], "--max-steps", out=tmp_path / "out")
    for value in ("0", "100000"):
        refused(capsys, ["facade", write(tmp_path / "ok.toml", 'panels = ["P1"]\n'), "--workers", value,
                         "--out", tmp_path / "out"], "--workers", out=tmp_path / "out")


def test_the_mesh_size_limit_is_stated_and_can_be_raised():
    """A membrane estimated above the limit is refused before meshing; a higher limit (or none) lets it
    through, and the estimate follows the real vertex count."""
    fine = MembraneConfig(edge=0.001, band_edge=0.0005)
    n = fine.vertex_estimate()
    assert n > MAX_VERTICES
    with pytest.raises(ConfigError, match=f"x.toml.membrane: .*about {n:,} vertices.* limit of {MAX_VERTICES:,}"):
        check_mesh_size(fine, "x.toml.membrane")
    check_mesh_size(fine, "x.toml.membrane", n)
    check_mesh_size(fine, "x.toml.membrane", None)
    coarse = MachineScene(supports=SquareBoards().supports(), membrane=MembraneConfig(edge=0.02, band_edge=0.004))
    n = coarse.mesh.n_vertices
    assert n / 2 <= coarse.membrane.vertex_estimate() <= 2 * n


def test_the_output_folder_is_checked_first(tmp_path, capsys):
    file = write(tmp_path / "taken", "x")
    refused(capsys, ["simulate", SCENE, "--out", file], "--out", "is a file")
    refused(capsys, ["simulate", SCENE, "--out", file / "sub"], "--out", "is a file", out=file / "sub")
    design = write(tmp_path / "d.toml", DESIGN)
    refused(capsys, ["design", design, "--out", file / "sub"], "--out", "is a file")
    full = tmp_path / "full"
    full.mkdir()
    write(full / "metrics.json", "{}")
    refused(capsys, ["simulate", SCENE, "--out", full], "--out", "--force")
    refused(capsys, ["design", design, "--out", full], "--out", "--force", "--resume")
    assert sorted(p.name for p in full.iterdir()) == ["metrics.json"]


def test_an_unwritable_output_folder_is_refused(tmp_path, capsys, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    if os.geteuid() == 0:  # root may write anywhere: the folder is read-only as a read-only mount would be
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, mode, **kw: (Path(p) != locked or not mode & os.W_OK)
                            and real(p, mode, **kw))
    refused(capsys, ["design", write(tmp_path / "d.toml", DESIGN), "--out", locked / "out"], "--out",
            "permission denied", out=locked / "out")


def _checkpoint(path: Path, **meta):
    np.savez(path, meta=json.dumps(meta), x=np.zeros((3, 3)))


@pytest.mark.parametrize("damage, fragment", [
    ("truncated", "damaged or truncated"), ("random", "damaged or truncated"),
    ("other_schema", "schema"), ("no_schema", "incomplete"), ("incomplete", "incomplete"),
])
def test_a_damaged_checkpoint_is_refused_with_what_to_do(damage, fragment, tmp_path, capsys):
    from flexmold_jax.design.checkpoint import SCHEMA

    out = tmp_path / "out"
    out.mkdir()
    ck = out / "checkpoint.npz"
    if damage == "random":
        ck.write_bytes(np.random.default_rng(0).bytes(4096))
    elif damage == "truncated":
        _checkpoint(ck, schema=SCHEMA, round=0)
        ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    elif damage == "other_schema":
        _checkpoint(ck, schema="flexmold_jax.checkpoint/0")
    elif damage == "no_schema":
        _checkpoint(ck, round=0, n_curves=4)
    else:
        _checkpoint(ck, schema=SCHEMA, round=0)
    before = ck.read_bytes()
    refused(capsys, ["design", write(tmp_path / "d.toml", DESIGN), "--out", out, "--resume"],
            str(ck), fragment, "delete it", "without --resume")
    assert ck.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["checkpoint.npz"]


def test_unreadable_configs_and_a_bad_environment(tmp_path, capsys, monkeypatch):
    refused(capsys, ["simulate", tmp_path], "is a folder")
    binary = tmp_path / "b.toml"
    binary.write_bytes(bytes(range(256)))
    refused(capsys, ["simulate", binary], "b.toml", "not UTF-8")
    refused(capsys, ["design", binary], "b.toml", "not UTF-8")
    monkeypatch.setenv("FLEXMOLD_BLAS_THREADS", "abc")
    refused(capsys, ["--help"], "FLEXMOLD_BLAS_THREADS", "'abc'")


# -- panels that the machine cannot make --------------------------------------------------------------

def _sheet(path, height, n=15, half=0.1):
    u = np.linspace(-half, half, n)
    X, Z = np.meshgrid(u, u, indexing="ij")
    P = np.stack([X.ravel(), height(X.ravel(), Z.ravel()), Z.ravel()], 1)
    tri = [[i * n + j, i * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
    tri += [[i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
    return P, np.array(tri)


def _mesh_file(path, P, tri):
    meshio.write(path, meshio.Mesh(P, [("triangle", np.asarray(tri, dtype=np.int32))]))
    return path


@pytest.mark.parametrize("shape, fragment", [
    ("dome", "dome"), ("plane", "flat"), ("tiny", "spans 1 x 1 mm"),
])
def test_panel_checks_say_what_the_panel_is(shape, fragment, tmp_path, capsys):
    height = {"dome": lambda x, z: -2.0 * (x**2 + z**2), "plane": lambda x, z: 0.0 * x,
              "tiny": lambda x, z: 2.0 * (x**2 + z**2)}[shape]
    P, tri = _sheet(tmp_path, height, half=0.0005 if shape == "tiny" else 0.1)
    path = _mesh_file(tmp_path / f"{shape}.ply", P, tri)
    code = cli.main(["panels", "--check", str(path), "--json"])
    out, err = capsys.readouterr()
    (row,) = json.loads(out)
    assert code == 1 and not row["fits"] and "Traceback" not in err
    text = "; ".join(row["problems"])
    assert fragment in text and "flip u or v" not in text and "foot-point" not in text, text


@pytest.mark.parametrize("defect, fragment", [("fin", "shared by more than two triangles"),
                                              ("zero_area", "zero area")])
def test_a_mesh_that_is_no_sheet_is_refused(defect, fragment, tmp_path, capsys):
    P, tri = _sheet(tmp_path, lambda x, z: 2.0 * (x**2 + z**2))
    if defect == "fin":  # a stray triangle standing on an inner edge
        a, b = tri[100][:2]
        P = np.vstack([P, (P[a] + P[b]) / 2 + [0.0, 0.05, 0.0]])
        tri = np.vstack([tri, [[a, b, len(P) - 1]]])
    else:  # every triangle on one line
        P = P.copy()
        P[:, 2] = 0.0
        P[:, 1] = 0.0
    path = _mesh_file(tmp_path / f"{defect}.ply", P, tri)
    refused(capsys, ["panels", "--check", path], f"{defect}.ply", fragment)
    cfg = write(tmp_path / "d.toml", f'[panel]\nfile = "{path.name}"\n')
    refused(capsys, ["design", cfg, "--out", tmp_path / "out"], fragment, out=tmp_path / "out")


def test_a_design_refused_at_its_first_fit_leaves_no_folder(tmp_path, capsys):
    P, tri = _sheet(tmp_path, lambda x, z: -2.0 * (x**2 + z**2))  # a dome
    _mesh_file(tmp_path / "dome.ply", P, tri)
    cfg = write(tmp_path / "d.toml", '[panel]\nfile = "dome.ply"\n[machine.membrane]\nedge = 0.02\n'
                                     'coarse_edge = 0.04\nband_edge = 0.004\n')
    code = cli.main(["design", str(cfg), "--out", str(tmp_path / "out"), "--quiet"])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and lines[-1].startswith("flexmold: error: ") and "dome" in lines[-1], err
    assert not (tmp_path / "out").exists()


# -- files, help, the progress bar ----------------------------------------------------------------------

@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_outputs_follow_the_umask(umask, tmp_path, capsys):
    old = os.umask(umask)
    try:
        assert cli.main(["panels", "TP1", "--json", "--out", str(tmp_path / "p")]) == 0
    finally:
        os.umask(old)
    capsys.readouterr()
    for name in ("panels.json", "panels.md"):
        assert (tmp_path / "p" / name).stat().st_mode & 0o777 == 0o666 & ~umask, name


def test_help_is_written_for_users(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    top = capsys.readouterr().out
    assert "thin layer" not in top and "flexmold: error:" in top and "docs/cli.md" in top
    for name in ("simulate", "design", "facade"):
        with pytest.raises(SystemExit):
            cli.main([name, "--help"])
        text = capsys.readouterr().out
        assert ".py" not in text.split("options:")[0] and "--force" in text and "--max-vertices" in text, name


def test_an_error_gets_its_own_line_after_a_progress_bar(monkeypatch, tmp_path, capsys):
    import flexmold_jax.machine as machine
    from tqdm.auto import tqdm

    from flexmold_jax.machine.deflate import DeflationError

    def failing(scene, p=None, *, progress=False):
        bar = tqdm(desc="deflating", unit="step")
        bar.update(3)
        raise DeflationError("contact did not settle")

    monkeypatch.setattr(machine, "deflate", failing)
    code = cli.main(["simulate", str(SCENE), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1
    assert any(line.startswith("flexmold: error: DeflationError: contact did not settle") for line in err.split("\n"))


# -- every field of every table: NaN, infinities, out of range, wrong types ----------------------------

def _scalar_kind(tp):
    """("bool" | "number" | "literal" | "text" | None, Literal args) for a field's type hint."""
    union = typing.get_origin(tp) in (typing.Union, types.UnionType)
    args = [a for a in typing.get_args(tp) if a is not type(None)] if union else [tp]
    kinds = set()
    words = []
    for a in args:
        if a is bool:
            kinds.add("bool")
        elif a in (int, float) or typing.get_origin(a) in (tuple, list):
            kinds.add("number")
        elif typing.get_origin(a) is typing.Literal:
            kinds.add("literal")
            words += list(typing.get_args(a))
        elif a is str:
            kinds.add("text")
    return kinds, words


def _fields(cls, table, skip=()):
    """(table, cls, field name) for every TOML key of dataclass ``cls`` read at ``table`` (nested tables walked)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init:
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            yield from _fields(tp, f"{table}.{f.name}" if table else f.name)
        else:
            yield table, cls, f.name


def _config_fields():
    from flexmold_jax.design.seams import SeamOptions

    scene = [("scene", *rest) for rest in _fields(MachineScene, "", skip=("supports",))]
    scene += [("scene", "square", SquareBoards, f.name) for f in dataclasses.fields(SquareBoards)]
    scene += [("scene", "supports", Support, name) for name in ("points", "radius")]
    design = [("design", *rest) for rest in _fields(MachineScene, "machine", skip=("supports", "panel_half_size"))]
    design += [("design", *rest) for rest in _fields(DesignOptions, "design")]
    facade = [("facade", "", experiment.FacadeConfig, name) for name in ("workers", "screen_limit")]
    facade += [("facade", *rest) for rest in _fields(SeamOptions, "seams")]
    return scene + design + facade


FIELDS = _config_fields()
BASE = {"scene": "[square]\n", "design": DESIGN, "facade": 'panels = ["P1"]\n'}
COMMAND = {"scene": "simulate", "design": "design", "facade": "facade"}


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(_toml(x) for x in v) + "]"


def _template(cls, name):
    """A well-formed value of field ``name`` (an array keeps its shape), to put a bad entry into."""
    if name == "points":
        return [[0.1, 0.05, -0.1], [0.1, 0.05, 0.1]]
    if name == "band_lines":
        return [[[0.1, -0.1], [0.1, 0.1]]]
    default = next(f.default for f in dataclasses.fields(cls) if f.name == name)
    return list(default) if isinstance(default, tuple) else default


def _bad_values(cls, name):
    """(strategy of values ``name`` must refuse, whether it is an array of numbers)."""
    kinds, words = _scalar_kind(typing.get_type_hints(cls)[name])
    wrong = st.one_of(st.text(alphabet="abcxyz019 ._-", max_size=8).filter(lambda s: s not in words),
                      st.just({"a": 1}))
    if kinds == {"text"}:  # a word from a set the class knows: anything but a string is wrong
        return st.one_of(st.booleans(), st.floats(allow_nan=True), st.integers(), st.just({"a": 1})), False
    if "bool" in kinds:
        return st.one_of(wrong, st.integers(-3, 3), st.floats(allow_nan=True)), False
    if "literal" in kinds and "number" not in kinds:
        return st.one_of(wrong, st.booleans(), st.floats(allow_nan=True)), False
    rng = field_ranges(cls).get(name)
    bad = [st.sampled_from([math.nan, math.inf, -math.inf]), st.booleans(), wrong]
    if rng is not None:  # finite values outside the declared interval
        if math.isfinite(rng.lo):
            bad.append(st.floats(-1e300, rng.lo, exclude_max=rng.lo_closed))
            bad.append(st.just(rng.lo - 1.0))
        if math.isfinite(rng.hi):
            bad.append(st.floats(rng.hi, 1e300, exclude_min=rng.hi_closed))
            bad.append(st.just(rng.hi * 1e6 if rng.hi > 0 else rng.hi + 1e6))
        if rng.integer:
            bad.append(st.floats(0.25, 0.75).map(lambda f: math.floor(rng.lo if math.isfinite(rng.lo) else 0) + 1 + f))
    return st.one_of(*bad), isinstance(_template(cls, name), list)


def _text(kind, table, name, value) -> str:
    if table == "supports":
        entries = {"points": [[0.1, 0.05, -0.1], [0.1, 0.05, 0.1]], "radius": 0.005, name: value}
        return "".join(f"{k} = {_toml(v)}\n" for k, v in entries.items()).join(["[[supports]]\n", ""])
    base = BASE[kind]
    if table == "":
        return f"{name} = {_toml(value)}\n" + base
    if kind == "scene" and table == "square":
        return f"[square]\n{name} = {_toml(value)}\n"
    return base + f"[{table}]\n{name} = {_toml(value)}\n"


def _load(kind, path):
    if kind == "scene":
        return load_scene(path)
    return experiment.load_design_config(path) if kind == "design" else experiment.load_facade_config(path)


def test_every_number_of_the_library_tables_declares_its_range():
    """The property test below asks for refusals outside each declared range: every number has one."""
    for kind, table, cls, name in FIELDS:
        kinds, _ = _scalar_kind(typing.get_type_hints(cls)[name])
        if "number" in kinds:
            assert name in field_ranges(cls), f"{cls.__name__}.{name} ({kind} [{table}]) declares no range"
    assert len(FIELDS) > 120


@pytest.mark.parametrize("kind, table, cls, name", FIELDS,
                         ids=[f"{k}:{t + '.' if t else ''}{n}" for k, t, _, n in FIELDS])
@settings(max_examples=10, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_every_field_refuses_bad_values(kind, table, cls, name, data, tmp_path_factory, capsys):
    """NaN, infinities, out-of-range and wrong-typed values of any field, in a whole value or one
    entry of an array: one line naming the key, exit 2, nothing written, in well under a second."""
    strategy, is_array = _bad_values(cls, name)
    value = data.draw(strategy)
    if is_array and data.draw(st.booleans()):  # a bad entry in a well-formed array
        arr = _template(cls, name)
        inner = arr
        while isinstance(inner[0], list):
            inner = inner[0]
        inner[0] = value
        value = arr
    tmp = tmp_path_factory.mktemp("cfg")
    path = write(tmp / "c.toml", _text(kind, table, name, value))
    with pytest.raises(ConfigError, match=re.escape(name)):
        _load(kind, path)
    refused(capsys, [COMMAND[kind], path, "--out", tmp / "out"], "c.toml", name, out=tmp / "out")


def test_docs_list_every_declared_range():
    """docs/cli.md's table of ranges names each key with the range the code checks."""
    from flexmold_jax.design.options import Ablations, MachineSearchOptions
    from flexmold_jax.design.weingarten import WeingartenOptions
    from flexmold_jax.machine.scene import ContactConfig, MaterialConfig, Schedule

    text = (ROOT / "docs" / "cli.md").read_text()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if line.startswith("| ")}
    for label, cls in (("top level of a scene, `[machine]`", MachineScene), ("`[membrane]`", MembraneConfig),
                       ("`[material]`", MaterialConfig), ("`[schedule]`", Schedule), ("`[contact]`", ContactConfig),
                       ("`[[supports]]`", Support), ("`[square]`", SquareBoards), ("`[design]`", DesignOptions),
                       ("`[design.weingarten]`", WeingartenOptions), ("`[design.search]`", MachineSearchOptions),
                       ("`[design.ablation]`", Ablations), ("top level of a facade", experiment.FacadeConfig)):
        for name, rng in field_ranges(cls).items():
            assert f"`{name}` {rng}" in rows[label], (label, name, str(rng))
