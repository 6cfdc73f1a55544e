"""Local executors: lazy imports in workers, the start method, identical results, Ctrl-C.

Import checks and start-method checks run in fresh interpreters (``python -c``): this test
process has imported CVXPY and may run threads (a Dask cluster, say).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rmpc_cli.errors import UserError
from rmpc_cli.execution.executors import (
    MAX_WORKERS_PER_CORE,
    Executor,
    Task,
    check_workers,
    fork_is_safe,
    in_flight,
    max_workers,
    pool_context,
)
from tests import gated
from tests.helpers import fingerprint, runner

#: every test here starts processes (interpreters, worker pools, gated sweeps)
pytestmark = pytest.mark.integration

LINUX = sys.platform.startswith("linux")
ROOT = Path(__file__).resolve().parents[2]  # so that ``tests.helpers`` imports
HEAVY = ("cvxpy", "scipy", "matplotlib", "numba")


def task_data(solver: str = "default", duration: float = 2.0, alpha: float = 1.0,
              noise: float = 0.05) -> dict[str, Any]:
    return {
        "name": "texec",
        "controller": {"model": "weight_tuning", "ts": 0.2, "horizon": 10,
                       "control_horizon": 5, "alpha": alpha, "solver": solver},
        "reference": {"shape": "step", "amplitude": 1.0, "t_step": 0.5},
        "disturbance": {"output_noise_std": noise, "seed": 3},
        "simulation": {"duration": duration},
    }


def python(code: str, *args: str, timeout: float = 120) -> Any:
    """Run ``code`` in a fresh interpreter; it prints one JSON document, returned here."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- lazy imports


PROBE = """
import json, os, sys
from rmpc_cli.execution.executors import Executor, Task

HEAVY = {heavy!r}

def loaded(_):
    return os.getpid(), sorted(m for m in HEAVY if m in sys.modules)

if __name__ == "__main__":
    data = json.loads(sys.argv[1])
    tasks = [Task(i, data, ".") for i in range(4)]
    with Executor(2) as ex:
        results = list(ex.run(tasks))
        # ask the workers themselves (several probes, so that both answer)
        probes = [ex._pool.submit(loaded, i).result() for i in range(8)]
    print(json.dumps({{"errors": [r.error for r in results], "method": ex.start_method,
                       "parent": loaded(0)[1], "workers": dict(probes)}}))
"""


@pytest.mark.parametrize(("solver", "expect_cvxpy"), [("default", False), ("osqp", True)])
def test_a_daqp_worker_never_imports_cvxpy(solver: str, expect_cvxpy: bool) -> None:
    """Workers of a default-solver sweep hold no CVXPY, SciPy or matplotlib; an osqp
    sweep does import CVXPY in its workers (so the check can see it)."""
    out = python(PROBE.format(heavy=HEAVY), json.dumps(task_data(solver)))
    assert out["errors"] == [""] * 4
    assert out["parent"] == [], "planning a sweep must not import them either"
    assert out["workers"], "no worker answered"
    # every worker of a default sweep is free of them; some worker of an osqp sweep ran one
    assert any("cvxpy" in mods for mods in out["workers"].values()) is expect_cvxpy
    for mods in out["workers"].values():
        assert "matplotlib" not in mods
        assert ("scipy" in mods) is ("cvxpy" in mods), "scipy comes with cvxpy, not alone"


def test_cli_start_does_not_import_cvxpy(tmp_path: Path) -> None:
    """``rmpc validate`` (which resolves the spec) and the sweep machinery stay light."""
    spec = tmp_path / "spec.yaml"
    spec.write_text(json.dumps(task_data()), encoding="utf-8")
    out = python(f"""
        import json, sys
        from typer.testing import CliRunner
        from rmpc_cli.cli import app
        import rmpc_cli.execution.executors, rmpc_cli.execution.sweep
        result = CliRunner().invoke(app, ["validate", {str(spec)!r}])
        print(json.dumps({{"code": result.exit_code,
                          "loaded": sorted(m for m in {HEAVY!r} if m in sys.modules)}}))
    """)
    assert out == {"code": 0, "loaded": []}


def test_cvxpy_solvers_still_work_and_import_cvxpy_on_demand() -> None:
    out = python("""
        import json, sys
        from rmpc_cli.controllers import qp
        before = "cvxpy" in sys.modules
        status = qp.cvxpy_status()
        print(json.dumps({"before": before, "after": "cvxpy" in sys.modules,
                          "status": status, "solvers": qp.installed_solvers()}))
    """)
    assert out["before"] is False
    assert out["after"] is True
    assert out["status"] == {"optimal": "optimal", "optimal_inaccurate": "inaccurate"}
    assert {"osqp", "clarabel"} <= set(out["solvers"])


# --------------------------------------------------------------------------- start method


@pytest.fixture
def busy_thread() -> Iterator[threading.Thread]:
    """Another Python thread running in this process for the duration of a test."""
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, daemon=True)
    thread.start()
    try:
        yield thread
    finally:
        stop.set()
        thread.join()


def test_no_fork_while_another_thread_runs(busy_thread: threading.Thread) -> None:
    assert not fork_is_safe()
    assert pool_context().get_start_method() in ("forkserver", "spawn")
    with Executor(2) as ex:
        assert ex.start_method is None, "workers must not be forked now"
        results = list(ex.run([Task(i, task_data(duration=1.0), ".") for i in range(2)]))
        assert ex.start_method in ("forkserver", "spawn")
    assert [r.error for r in results] == ["", ""]


@pytest.mark.skipif(not LINUX, reason="plain fork is used on Linux only")
def test_fork_when_single_threaded_and_workers_start_on_enter() -> None:
    """Entering the executor forks every worker at once, so that a thread started after
    (the progress bar) cannot be running at fork time."""
    out = python("""
        import json, multiprocessing, threading
        from rmpc_cli.execution.executors import Executor, Task, fork_is_safe
        data = {"name": "t", "controller": {"model": "weight_tuning"},
                "reference": {"shape": "step"}, "simulation": {"duration": 1.0}}
        safe = fork_is_safe()
        with Executor(2) as ex:
            method = ex.start_method
            workers = len(multiprocessing.active_children())
            stop = threading.Event()
            threading.Thread(target=stop.wait, daemon=True).start()  # like the progress bar
            results = list(ex.run([Task(i, data, ".") for i in range(3)]))
            stop.set()
        print(json.dumps({"safe": safe, "method": method, "workers": workers,
                          "errors": [r.error for r in results]}))
    """)
    assert out == {"safe": True, "method": "fork", "workers": 2, "errors": ["", "", ""]}


@pytest.mark.skipif(not LINUX, reason="plain fork is used on Linux only")
def test_the_sweep_command_forks_its_workers_before_the_progress_bar(tmp_path: Path) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(json.dumps(task_data(duration=1.0)), encoding="utf-8")
    out = python(f"""
        import json, threading
        from typer.testing import CliRunner
        from rmpc_cli.execution import executors
        from rmpc_cli.cli import app
        seen = []
        start = executors.Executor._start_pool
        def spy(self, workers):
            seen.append(threading.active_count())
            pool = start(self, workers)
            seen.append(self.start_method)
            return pool
        executors.Executor._start_pool = spy
        result = CliRunner().invoke(app, ["sweep", "alpha", "--spec", {str(spec)!r},
                                          "--values", "1,2,3", "--workers", "2",
                                          "--no-plots", "--out", {str(tmp_path / "out")!r}])
        print(json.dumps({{"code": result.exit_code, "seen": seen}}))
    """)
    assert out == {"code": 0, "seen": [1, "fork"]}


# --------------------------------------------------------------------------- results


TASKS = [task_data(alpha=alpha, noise=noise)
         for alpha, noise in [(0.5, 0.0), (0.5, 0.05), (2.8, 0.0), (2.8, 0.05), (1.0, 0.02)]]


def _tasks() -> list[Task]:
    return [Task(i, data, ".") for i, data in enumerate(TASKS)]


def test_results_are_bit_identical_in_process_and_from_a_forkserver(
        busy_thread: threading.Thread) -> None:
    with Executor(1) as ex:
        serial = fingerprint(ex.run(_tasks()))
    with Executor(2) as ex:
        served = fingerprint(ex.run(_tasks()))
        assert ex.start_method in ("forkserver", "spawn")
    assert served == serial
    assert len({p[2] for p in serial}) == len(TASKS), "the tasks should differ"


@pytest.mark.skipif(not LINUX, reason="plain fork is used on Linux only")
def test_results_are_bit_identical_in_process_and_forked() -> None:
    out = python("""
        import json, sys
        from rmpc_cli.execution.executors import Executor, Task
        from tests.helpers import fingerprint
        tasks = [Task(i, d, ".") for i, d in enumerate(json.loads(sys.argv[1]))]
        with Executor(1) as ex:
            serial = fingerprint(ex.run(tasks))
        with Executor(2) as ex:
            forked = fingerprint(ex.run(tasks))
            method = ex.start_method
        print(json.dumps({"method": method, "serial": serial, "forked": forked}))
    """, json.dumps(TASKS))
    assert out["method"] == "fork"
    assert out["forked"] == out["serial"]
    with Executor(1) as ex:  # and this process computes the same
        assert fingerprint(ex.run(_tasks())) == out["serial"]


def test_pool_submission_is_bounded_and_results_stay_bit_identical(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """At most ``in_flight(workers)`` tasks are submitted and not yet collected, and a grid
    several times that size gives every result, the same as in process."""
    from concurrent.futures import ProcessPoolExecutor

    from rmpc_cli.execution import executors

    many = [Task(i, task_data(alpha=0.5 + 0.1 * i, duration=1.0, noise=0.05 * (i % 3)), ".")
            for i in range(5 * in_flight(2))]
    with Executor(1) as ex:
        serial = fingerprint(ex.run(many))
    submitted: list[int] = []
    real_submit = ProcessPoolExecutor.submit

    def counting(pool: ProcessPoolExecutor, fn: Any, /, *args: Any, **kwargs: Any) -> Any:
        if fn is executors.compute:
            submitted.append(args[0].index)
        return real_submit(pool, fn, *args, **kwargs)

    monkeypatch.setattr(ProcessPoolExecutor, "submit", counting)
    ahead: list[int] = []
    collected = []
    with Executor(2) as ex:
        for result in ex.run(many):
            ahead.append(len(submitted) - len(collected))
            collected.append(result)
    assert max(ahead) <= in_flight(2) < len(many)
    assert max(ahead) > 2, "the workers should have work queued ahead"
    assert sorted(submitted) == list(range(len(many)))
    assert submitted == sorted(submitted), "tasks are submitted in grid order"
    assert fingerprint(iter(collected)) == serial


# --------------------------------------------------------------------------- Ctrl-C


SLOW = """\
name: tslow
controller: {model: weight_tuning, ts: 0.05, horizon: 20, control_horizon: 5}
reference: {shape: sine, amplitude: 1.0, frequency: 0.1}
simulation: {duration: 60.0}
"""


def _stat(pid: int) -> list[str] | None:
    """Fields of ``/proc/PID/stat`` after the command name (state, ppid, ...)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text(encoding="utf-8").rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _children(pid: int) -> set[int]:
    kids: set[int] = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat(int(entry.name))
            if fields is not None and fields[1] == str(pid):
                kids.add(int(entry.name))
    return kids


def _alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] != "Z"


def _wait_for(condition: Any, what: str, timeout: float = 120.0) -> None:
    """Poll ``condition()`` (observable state) until true; fail after a generous timeout."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _gated_sweep(tmp_path: Path, ignore_sigint: bool = False
                 ) -> tuple[subprocess.Popen[str], Path, Path]:
    """A two-worker ``rmpc sweep`` whose every run blocks at a gate (:mod:`tests.gated`).

    Returns the process, the gate folder and the results root once both workers are inside
    a run: the sweep is then certainly mid-way, however fast the machine is.
    """
    spec = tmp_path / "slow.yaml"
    spec.write_text(SLOW, encoding="utf-8")
    out, gate = tmp_path / "results", tmp_path / "gate"
    gate.mkdir()
    cmd = [sys.executable, "-m", "tests.gated", str(gate), "0", "sweep", "alpha",
           "--spec", str(spec), "--values", "0.5,1,1.5,2,2.5,3,3.5,4", "--workers", "2",
           "--no-plots", "--out", str(out)]
    # output to files, not pipes: workers that outlive the sweep would hold a pipe open
    with (tmp_path / "stdout").open("w") as so, (tmp_path / "stderr").open("w") as se:
        # ignore_sigint: start it as a background job of a non-interactive shell would
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=so, stderr=se, text=True,
                                preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
                                if ignore_sigint else None)
    try:
        _wait_for(lambda: proc.poll() is not None
                  or len({f.name.split("-")[1] for f in gated.started(gate)}) >= 2,
                  "both workers to start a run")
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    assert proc.poll() is None, (tmp_path / "stderr").read_text()
    return proc, gate, out


@pytest.mark.skipif(not LINUX, reason="reads /proc")
@pytest.mark.parametrize("ignore_sigint", [False, True])
def test_ctrl_c_stops_a_two_worker_sweep_and_its_workers(tmp_path: Path,
                                                         ignore_sigint: bool) -> None:
    """Also when the suite itself runs with SIGINT ignored (started with ``&`` by a script):
    the gated CLI restores Ctrl-C as at a terminal, so the test does not hang then."""
    proc, _, out = _gated_sweep(tmp_path, ignore_sigint)
    try:
        workers = _children(proc.pid)
        assert len(workers) >= 2, "the workers are not children of the sweep"
        os.kill(proc.pid, signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = (tmp_path / "stderr").read_text()
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr
    assert "Traceback" not in stderr
    _wait_for(lambda: not any(_alive(w) for w in workers), "the workers to stop", 60)
    assert not (out / "tslow" / "summary.csv").exists()


@pytest.mark.skipif(not LINUX, reason="reads /proc")
def test_workers_die_when_the_sweep_is_killed_with_sigkill(tmp_path: Path) -> None:
    """kill -9 of the parent runs no cleanup code: the workers must die by themselves."""
    proc, gate, _ = _gated_sweep(tmp_path)
    try:
        workers = _children(proc.pid)
        assert len(workers) >= 2, "the workers are not children of the sweep"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        _wait_for(lambda: not any(_alive(w) for w in workers),
                  "the workers to die with their parent", 60)
    finally:
        (gate / "release").touch()   # if they did not, let them finish instead of hanging
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_workers_must_be_within_one_and_a_multiple_of_the_cores() -> None:
    top = MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)
    assert max_workers() == top
    for bad in (0, -1, top + 1):
        with pytest.raises(UserError, match="--workers: must be between 1 and"):
            check_workers(bad)
    assert check_workers(1) == 1
    assert check_workers(top) == top


@pytest.mark.parametrize("command", ["sweep", "reproduce"])
@pytest.mark.parametrize("workers", ["0", "100000"])
def test_a_bad_workers_flag_is_exit_2_before_anything_runs(
        command: str, workers: str, tmp_path: Path) -> None:
    from rmpc_cli.cli import app

    args = ["alpha", "--values", "1"] if command == "sweep" else ["--quick"]
    out = tmp_path / "results"
    result = runner.invoke(app, [command, *args, "--workers", workers, "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert "--workers" in result.output
    assert not out.exists()


ORPHAN = """
import os, sys
import rmpc_cli.execution.executors as ex
if sys.argv[1] == "watchdog":
    ex._die_with_parent = lambda: False   # as where prctl does not exist
parent = os.getpid()
ready_r, ready_w = os.pipe()
child = os.fork()
if child == 0:
    ex._worker_init(parent)
    os.write(ready_w, b"1")
    while True:      # a worker busy computing, forever
        pass
os.read(ready_r, 1)  # the child has armed its death signal or its watchdog
print(child, flush=True)
os._exit(0)          # like kill -9: no cleanup runs
"""


@pytest.mark.skipif(not LINUX, reason="reads /proc")
@pytest.mark.parametrize("mechanism", ["prctl", "watchdog"])
def test_a_worker_dies_when_its_parent_dies(mechanism: str) -> None:
    proc = subprocess.run([sys.executable, "-c", ORPHAN, mechanism], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=True)
    child = int(proc.stdout.split()[0])
    try:
        _wait_for(lambda: not _alive(child), "the orphaned worker to exit", 60)
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)


FORKSERVER_ORPHANS = """
import json, threading, time
from rmpc_cli.execution.executors import Executor

if __name__ == "__main__":
    threading.Thread(target=time.sleep, args=(600,), daemon=True).start()
    with Executor(2) as ex:   # another thread runs: the workers come from a fork server
        pool = ex._start_pool(2)
        futures = [pool.submit(time.sleep, 600) for _ in range(2)]
        while len(pool._processes) < 2:
            time.sleep(0.01)
        print(json.dumps({"method": ex.start_method,
                          "workers": [p.pid for p in pool._processes.values()]}), flush=True)
        time.sleep(600)
"""


@pytest.mark.skipif(not LINUX, reason="reads /proc")
def test_fork_server_workers_die_when_the_parent_is_killed(tmp_path: Path) -> None:
    """A fork server outlives its parent while its workers run: they watch the parent."""
    with (tmp_path / "stderr").open("w") as se:
        proc = subprocess.Popen([sys.executable, "-c", FORKSERVER_ORPHANS], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=se, text=True)
    workers: list[int] = []
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()   # blocks until both workers exist
        proc.stdout.close()
        assert line, (tmp_path / "stderr").read_text()
        info = json.loads(line)
        assert info["method"] == "forkserver"
        workers = info["workers"]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        _wait_for(lambda: not any(_alive(w) for w in workers),
                  "the fork server's workers to exit", 60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for w in workers:
            if _alive(w):
                os.kill(w, signal.SIGKILL)


def test_a_cancelled_pool_has_no_manager_thread_left() -> None:
    """Leaving the executor early (Ctrl-C) ends the pool's manager thread before returning:
    one still running at interpreter exit races CPython 3.11's exit hook on its wakeup pipe
    ("Exception ignored ... Bad file descriptor" after the interrupted line)."""
    ex = Executor(2)
    manager: threading.Thread | None = None

    def interrupted_run() -> None:
        nonlocal manager
        with ex:
            pool = ex._start_pool(2)
            futures = [pool.submit(time.sleep, 60) for _ in range(2)]
            manager = pool._executor_manager_thread  # type: ignore[attr-defined]
            _wait_for(lambda: all(f.running() for f in futures), "both workers to start")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        interrupted_run()
    assert manager is not None
    assert not manager.is_alive()
