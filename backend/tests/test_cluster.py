"""Ray executor: same result as the local pool; a real head + worker (the compose file's commands);
a worker killed mid-batch is replaced and its chunk retried, so the run finishes unchanged."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import ray  # noqa: E402  (cluster extra; a missing install must fail, not skip)

from physmotion.physics.executors.cluster import RayExecutor  # noqa: E402
from physmotion.physics.executors.local import LocalExecutor, MultiWindowExecutor, WorkerError  # noqa: E402
from physmotion.physics.optimize import config_for_budget, substeps_for  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from test_optimize import TINY, _run, standing_problem  # noqa: E402

pytestmark = pytest.mark.slow  # a local Ray and a Ray cluster of separate processes

# The commands docker-compose.yml runs (test_compose.py checks they are the same strings).
HEAD_CMD = (
    "ray start --head --node-ip-address={ip} --port={port} --num-cpus={cpus} "
    "--include-dashboard=false --disable-usage-stats --block"
)
WORKER_CMD = "ray start --address={head}:{port} --node-ip-address={ip} --num-cpus={cpus} --disable-usage-stats --block"


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _kill_session(proc: subprocess.Popen) -> None:
    """Stop a `ray start --block` we started in its own session: SIGTERM, then SIGKILL every process
    of that session (raylet, gcs, workers) by id."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    try:
        proc.wait(3)
    except subprocess.TimeoutExpired:
        pass
    out = subprocess.run(["ps", "-eo", "pid=,sid="], capture_output=True, text=True).stdout
    for line in out.splitlines():
        pid, sid = map(int, line.split())
        if sid == proc.pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        pass


@pytest.fixture(scope="module")
def problem():
    prob = standing_problem(T=12)
    cfg = config_for_budget("fast", **TINY)
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    ref = _run(prob, cfg, executor=LocalExecutor(prob.body, None, dt, n_workers=2))
    return prob, cfg, dt, ref


def _same(a, b):
    """The same rollouts and choices; a loss may differ in its last bit between processes (numpy's
    sums of the same numbers can round differently: measured 2.2e-16 between the inline and the
    local executor on the benchmark walk), so losses compare to 1e-12, never as bits."""
    assert len(a) == len(b)
    for wa, wb in zip(a, b):
        assert np.allclose(wa.loss_history, wb.loss_history, rtol=1e-12, atol=0)
    assert np.allclose(a[-1].record.base_pos, b[-1].record.base_pos, rtol=0, atol=1e-12)


def test_local_ray_equals_the_local_pool(problem, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    prob, cfg, dt, ref = problem
    assert not ray.is_initialized()
    ex = RayExecutor(prob.body, None, dt, n_workers=2)
    assert ex._started_ray and ray.available_resources().get("CPU", 0) >= 0
    assert isinstance(ex, MultiWindowExecutor)  # the protocol the optimizer and parallel segments use
    _same(ref, _run(prob, cfg, executor=ex))
    assert not ray.is_initialized()  # the Ray it started is shut down on close


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A Ray head and one worker node as separate processes, on 127.0.0.1, one CPU each."""
    port = _free_port()
    env = dict(
        os.environ,
        RAY_USAGE_STATS_ENABLED="0",
        PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
    )
    logs = tmp_path_factory.mktemp("ray")
    procs = []
    try:
        head = HEAD_CMD.format(ip="127.0.0.1", port=port, cpus=1)
        procs.append(
            subprocess.Popen(
                head.split(),
                env=env,
                start_new_session=True,
                stdout=open(logs / "head.log", "w"),
                stderr=subprocess.STDOUT,
            )
        )
        deadline = time.time() + 40
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), 0.2).close()
                break
            except OSError:
                assert time.time() < deadline and procs[0].poll() is None, (logs / "head.log").read_text()
                time.sleep(0.2)
        worker = WORKER_CMD.format(head="127.0.0.1", port=port, ip="127.0.0.1", cpus=1)
        procs.append(
            subprocess.Popen(
                worker.split(),
                env=env,
                start_new_session=True,
                stdout=open(logs / "worker.log", "w"),
                stderr=subprocess.STDOUT,
            )
        )
        address = f"127.0.0.1:{port}"
        ray.init(address=address, logging_level="warning", log_to_driver=False)
        while ray.cluster_resources().get("CPU", 0) < 2:
            assert time.time() < deadline, (logs / "worker.log").read_text()
            time.sleep(0.2)
        assert len([n for n in ray.nodes() if n["Alive"]]) == 2
        ray.shutdown()  # the executor connects by itself, through RAY_ADDRESS
        yield address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for p in reversed(procs):
            _kill_session(p)


def test_cluster_through_ray_address_survives_killed_workers(problem, cluster, monkeypatch):
    prob, cfg, dt, ref = problem
    monkeypatch.setenv("RAY_ADDRESS", cluster)
    ex = RayExecutor(prob.body, None, dt, n_workers=2)
    assert not ex._started_ray
    nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
    assert len(nodes) == 2
    batches = []

    def chaos(ex):  # tasks of this batch are in flight: kill a worker process, then an actor
        batches.append(1)
        if len(batches) == 3:
            os.kill(ex.pids[1], signal.SIGKILL)
        if len(batches) == 9:
            ray.kill(ex.actors[0], no_restart=True)

    ex._after_submit = chaos
    try:
        res = _run(prob, cfg, executor=ex)
    finally:
        restarts = ex.restarts
        ray.shutdown()
    assert len(batches) > 9 and restarts >= 2
    _same(ref, res)


def test_bounded_retries_give_a_clear_error(problem, cluster, monkeypatch):
    prob, cfg, dt, _ = problem
    monkeypatch.setenv("RAY_ADDRESS", cluster)
    ex = RayExecutor(prob.body, None, dt, n_workers=2, max_retries=0)
    ex._after_submit = lambda ex: ray.kill(ex.actors[1], no_restart=True)
    try:
        with pytest.raises(WorkerError, match="lost 1 times"):
            _run(prob, cfg, executor=ex)
    finally:
        ray.shutdown()


def test_a_reconstruction_through_the_cluster_with_a_killed_worker(cluster, monkeypatch):
    """The whole pipeline (detections -> result file) with `executor="ray"`, a worker process
    killed mid-batch: same windows as in-process, and the result validates."""
    from physmotion import reconstruct
    from physmotion.bench.synth import make_clip
    from physmotion.io import schema

    det, _ = make_clip("walk", max_frames=14)
    rec = reconstruct.Reconstruction(det)
    cfg = config_for_budget("fast", window_frames=8, overlap_frames=3, popsize=6, iterations=3)
    ref = rec.optimize(cfg, workers=0)

    made = []
    original = reconstruct.make_executor

    def make(*a, **kw):
        ex = original(*a, **kw)
        made.append(ex)
        calls = []

        def chaos(ex):
            calls.append(1)
            if len(calls) == 2:
                os.kill(ex.pids[0], signal.SIGKILL)

        ex._after_submit = chaos
        return ex

    monkeypatch.setattr(reconstruct, "make_executor", make)
    monkeypatch.setenv("RAY_ADDRESS", cluster)
    try:
        windows = rec.optimize(cfg, executor="ray", workers=2)
    finally:
        ray.shutdown()
    assert isinstance(made[0], RayExecutor) and made[0].restarts >= 1
    _same(ref, windows)
    res = rec.result(cfg, windows, budget="fast", executor="ray")
    schema.validate("result", res)
