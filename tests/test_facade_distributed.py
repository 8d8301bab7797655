"""``flexmold facade --scheduler`` on a real cluster: a ``dask scheduler`` and two ``dask worker``
processes on loopback, running two real (coarse) panel designs.

The second test kills one worker while both panels are designing. The scheduler is started with no
retries (``allowed-failures = 0``), so the panel on the killed worker fails and must be reported by
name while the other finishes; ``--resume`` then designs only the failed panel and reuses the other.
"""
import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from contextlib import contextmanager

import pytest
from conftest import coarse_facade

from flexmold_jax import cli

# two panels, each a real design on a coarse mesh: one round of two steps, verified
TINY = coarse_facade(rounds=1, max_steps=2, seams="passes = 0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def cluster(n_workers: int, scheduler_env=None):
    """(address, worker processes) of a scheduler and ``n_workers`` single-thread workers on loopback."""
    from dask.distributed import Client

    dask = shutil.which("dask")
    if dask is None:
        pytest.fail("the `dask` command (dask.distributed's CLI) is not on PATH; install the test extras")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, **(scheduler_env or {}))
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=env, **quiet)]
    try:
        workers = [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--name", f"w{k}"],
                                    **quiet) for k in range(n_workers)]
        procs += workers
        with Client(address, timeout="60s") as c:
            c.wait_for_workers(n_workers, timeout=120)
        yield address, workers
    finally:
        for p in reversed(procs):
            p.kill()
            p.wait()


def _facade(tmp_path, address, *extra):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    out = tmp_path / "out"
    code = cli.main(["facade", str(cfg), "--scheduler", address, "--out", str(out), "--quiet", *extra])
    return code, json.loads((out / "facade.json").read_text()), out


def test_two_panels_on_a_scheduler_and_two_workers(tmp_path):
    with cluster(2) as (address, _):
        code, record, out = _facade(tmp_path, address)
    assert code == 0 and record["n_failed"] == 0 and record["workers"] == 2
    assert record["scheduler"] == address
    for row in record["panels"]:
        m = row["metrics"]
        assert m["verification"]["mae_mm"] < 5.0 and m["verification"]["max_mm"] >= m["verification"]["mae_mm"]
        assert (out / row["panel"] / "verification.vtu").is_file()


def test_a_killed_worker_fails_its_panel_by_name_and_resume_finishes(tmp_path):
    from dask.distributed import Client

    no_retry = {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
    with cluster(2, no_retry) as (address, workers):
        result = {}
        run = threading.Thread(target=lambda: result.update(zip(("code", "record", "out"), _facade(tmp_path, address))))
        run.start()
        with Client(address) as c:  # wait until both workers design a panel, then kill the first
            deadline = time.time() + 120
            while time.time() < deadline and sum(bool(v) for v in c.processing().values()) < 2:
                time.sleep(0.5)
            busy = {info["name"]: addr for addr, info in c.scheduler_info()["workers"].items()}
            assert len(busy) == 2
            doomed = next(k for k, v in c.processing().items() if v and k == busy["w0"])
            victim = c.processing()[doomed][0].removeprefix("design-")
        os.kill(workers[0].pid, signal.SIGKILL)
        run.join(timeout=600)
        record = result["record"]
        failed = [r["panel"] for r in record["panels"] if r.get("error")]
        assert failed == [victim] and record["n_failed"] == 1 and result["code"] == 1
        assert "KilledWorker" in next(r["error"] for r in record["panels"] if r.get("error"))
        assert victim in (result["out"] / "facade.md").read_text()
        # the rest of the facade on the surviving worker: only the failed panel is designed again
        code, again, _ = _facade(tmp_path, address, "--resume")
    assert code == 0 and again["n_failed"] == 0
    reused = {r["panel"]: bool(r.get("reused")) for r in again["panels"]}
    assert reused == {victim: False, ({"P5", "P8"} - {victim}).pop(): True}
