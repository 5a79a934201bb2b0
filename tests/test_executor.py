"""The studies' executor (orchestrator/analysis/executor.py): results in task order, a failing task
reported with its name and error while the others go on, option errors; inline here, on a
LocalCluster and on a real `dask scheduler` + two `dask worker` processes in the multiprocess ones,
and Ctrl-C (SIGINT) closing the local cluster with no process left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator import cli
from orchestrator.analysis.executor import Executor, ExecutorError, Task, check_options

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"


def square(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


def tasks(values) -> list[Task]:
    return [Task(f"t{x}", square, (x,)) for x in values]


def check_outcomes(executor: Executor) -> None:
    seen = []
    outcomes = executor.run(tasks([3, -1, 0, 2]), on_done=lambda i, o: seen.append(i))
    assert [o.name for o in outcomes] == ["t3", "t-1", "t0", "t2"]
    assert [o.value for o in outcomes] == [9, None, 0, 4]
    assert [o.ok for o in outcomes] == [True, False, True, True]
    assert outcomes[1].error == "ValueError: negative: -1"
    assert sorted(seen) == [0, 1, 2, 3]


def test_a_local_cluster_is_no_bigger_than_the_study():
    assert Executor(jobs=4, tasks=3).workers == 3 and Executor(jobs=2, tasks=9).workers == 2
    assert Executor(tasks=1).workers == 1 and Executor().workers == os.cpu_count()


def test_inline_results_in_task_order_and_a_failure_does_not_stop_the_others():
    with Executor(jobs=1) as ex:
        assert ex.inline and ex.client is None and "inline" in ex.description
        check_outcomes(ex)
        assert ex.run([]) == []


@pytest.mark.parametrize(
    "jobs, scheduler, fragment",
    [
        (0, None, r"--jobs 0 is invalid; valid: an integer >= 1 \(1 = inline"),
        (-2, None, r"--jobs -2 is invalid"),
        (2, "tcp://127.0.0.1:1", r"give one of them, not both"),
        (None, "nowhere", r"--scheduler 'nowhere' is invalid; valid: a scheduler address tcp://HOST:PORT"),
    ],
)
def test_bad_options_name_the_option_the_value_and_what_is_valid(jobs, scheduler, fragment):
    with pytest.raises(ExecutorError, match=fragment):
        check_options(jobs, scheduler)


@pytest.mark.parametrize(
    "flags, fragment",
    [
        (["--jobs", "0"], "--jobs 0 is invalid"),
        (["--scheduler", "no-such-file"], "--scheduler 'no-such-file' is invalid"),
    ],
)
def test_the_study_verbs_exit_2_on_a_bad_executor_option(tmp_path, capsys, flags, fragment):
    code = cli.main(["experiment", "sweep", str(QUICK), "--out", str(tmp_path / "o"), *flags])
    assert code == 2
    assert fragment in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before anything was written


@pytest.mark.multiprocess
@pytest.mark.timeout(180)
def test_local_cluster_results_in_task_order_and_closed_after():
    with Executor(jobs=2) as ex:
        assert "local cluster of 2 worker processes" in ex.description
        ex.wait_ready()  # the cluster starts in the background
        ex.client.wait_for_workers(2, timeout=120)
        check_outcomes(ex)
        cluster = ex.cluster
    assert ex.client is None and ex.cluster is None
    assert cluster.status.name == "closed"


@pytest.mark.multiprocess
@pytest.mark.timeout(180)
def test_an_interrupt_cancels_the_futures_and_closes_the_cluster():
    def interrupt(i, outcome):
        raise KeyboardInterrupt

    ex = Executor(jobs=2)
    with pytest.raises(KeyboardInterrupt), ex:
        ex.wait_ready()
        ex.client.wait_for_workers(2, timeout=120)
        cluster = ex.cluster
        ex.run(tasks(range(6)), on_done=interrupt)
    assert cluster.status.name == "closed" and ex.client is None


def _descendants(pid: int):
    import psutil  # a dependency of distributed: the process tree of the command

    return psutil.Process(pid).children(recursive=True)


@pytest.mark.multiprocess
@pytest.mark.timeout(240)
def test_ctrl_c_on_a_sweep_closes_the_local_cluster_and_leaves_no_process(tmp_path):
    """SIGINT to the command alone (not its process group): the command itself must stop its
    worker processes; it exits 130."""
    import psutil  # a dependency of distributed: waiting for the worker processes to be gone

    args = [sys.executable, "-m", "orchestrator.cli", "experiment", "sweep", str(QUICK), "--no-progress"]
    args += ["--set", "agent.tracking.method=fosmo-fotsmc,smo-smc", "--jobs", "2", "--out", str(tmp_path)]
    proc = subprocess.Popen(args, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT)
    children = []
    try:
        for line in proc.stderr:  # readiness: the line printed once the cluster is up
            if line.startswith("running 2 variants on a local cluster"):
                break
        else:
            pytest.fail(f"the sweep exited ({proc.wait(timeout=60)}) before starting its cluster")
        children = _descendants(proc.pid)
        assert children, "the local cluster's worker processes"
        os.kill(proc.pid, signal.SIGINT)
        proc.stderr.read()
        assert proc.wait(timeout=120) == 130
        _, alive = psutil.wait_procs(children, timeout=60)
        assert alive == []
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=60)
        for child in children:
            try:
                child.kill()
            except psutil.NoSuchProcess:
                pass


def start_dask_cluster(tmp_path: Path, workers: int = 2) -> list[subprocess.Popen]:
    """A `dask scheduler` on loopback (port 0) writing its scheduler file, and ``workers`` `dask
    worker` processes reading it (one thread each); the caller waits for them by a client."""
    bin_dir = Path(sys.executable).parent
    scheduler_file = tmp_path / "scheduler.json"
    common = dict(cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    scheduler = [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1"]
    scheduler += ["--port", "0", "--dashboard-address", ":0", "--scheduler-file", str(scheduler_file)]
    procs = [subprocess.Popen(scheduler, **common)]
    for i in range(workers):
        worker = [str(bin_dir / "dask"), "worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1"]
        worker += ["--host", "127.0.0.1", "--name", f"w{i}", "--no-dashboard"]
        procs.append(subprocess.Popen(worker, **common))
    return procs


def stop_dask_cluster(procs: list[subprocess.Popen]) -> None:
    for p in reversed(procs):  # workers first, then the scheduler
        if p.poll() is None:
            p.terminate()
    for p in reversed(procs):
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=60)


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_sweep_on_a_dask_scheduler_and_two_workers_equals_the_inline_sweep(tmp_path):
    from distributed import Client  # heavy: only this test talks to the cluster itself

    env_dir = tmp_path / "cluster"
    env_dir.mkdir()
    procs = start_dask_cluster(env_dir)
    try:
        scheduler_file = env_dir / "scheduler.json"
        with Client(scheduler_file=str(scheduler_file), timeout=120) as client:
            client.wait_for_workers(2, timeout=120)
            assert len(client.scheduler_info()["workers"]) == 2
        common = [str(QUICK), "--no-progress", "--set", "simulation.stop_time=6.0"]
        common += ["--set", "agent.tracking.method=fosmo-fotsmc,smo-smc", "--window", "1"]
        events = ["--set", "agent.follower.trigger.chi_min=0.2,0.25"]
        # the quick scenario's events (8 s, 12 s) lie after 6 s: run a copy without them
        text = QUICK.read_text(encoding="utf-8").split("[[events]]")[0] + '[failure]\npolicy = "stop"\n'
        short = tmp_path / "quick_formation.toml"
        short.write_text(text, encoding="utf-8")
        common[0] = str(short)
        assert (
            cli.main(["experiment", "sweep", *common, *events, "--jobs", "1", "--out", str(tmp_path / "a")])
            == 0
        )
        cluster_args = ["--scheduler", str(scheduler_file), "--out", str(tmp_path / "b")]
        assert cli.main(["experiment", "sweep", *common, *events, *cluster_args]) == 0
        inline = (tmp_path / "a" / "results.csv").read_bytes()
        assert inline == (tmp_path / "b" / "results.csv").read_bytes()
        assert inline.count(b"\r\n") == 1 + 4 * 3  # header + 4 variants x 3 vehicles
    finally:
        stop_dask_cluster(procs)
