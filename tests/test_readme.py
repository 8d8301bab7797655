"""The README's Python quickstart runs as written (in a fresh process, in a scratch folder)."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _python_blocks():
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


def test_the_readme_python_quickstart_designs_and_writes_a_mold(tmp_path):
    """The block designs TP1 on the coarse demo mesh, prints the verified MAE and p*, and writes the
    design's folder; the printed MAE is the one in its metrics.json, and the verification (a
    re-simulation from scratch) is within a millimetre of the target on this coarse mesh."""
    (block,) = _python_blocks()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    mae, p_star = map(float, proc.stdout.split()[-2:])
    out = tmp_path / "out" / "quickstart"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["verification"]["mae_mm"] == mae and metrics["p_star_pa"] == p_star
    assert 0 < mae < 1.0 and -2000.0 <= p_star <= -600.0
    for name in ("curves.csv", "curves.dxf", "membrane.vtu", "membrane.ply", "target.vtu", "machine.json",
                 "fig11_row.png"):
        assert (out / name).stat().st_size > 0, name
