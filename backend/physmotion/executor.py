"""Where rollouts run. Every executor wraps the same `rollout.Evaluator`.

- `InlineExecutor`: in this process (tests, tiny jobs).
- `LocalExecutor`: N warm worker processes (default: one per core). Each builds its physics world
  once; a window's context is broadcast once, then each CMA-ES generation is split into N equal
  chunks. Results do not depend on N (every rollout restores the same saved state).
- `RayExecutor` (physmotion.cluster): the same protocol on Ray actors.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import traceback

import numpy as np

from .body import Body
from .rollout import Evaluator, WindowContext


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


class InlineExecutor:
    def __init__(self, body: Body, scene: dict | None, dt_s: float, solver_iterations: int = 10):
        self.ev = Evaluator(body, scene, dt_s, solver_iterations)
        self.n_workers = 1

    def set_context(self, ctx: WindowContext) -> None:
        self.ev.set_context(ctx)

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        return self.ev.evaluate(np.asarray(X))

    def detail(self, x: np.ndarray):
        return self.ev.detail(np.asarray(x))

    def close(self) -> None:
        self.ev.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _worker_main(conn, body, scene, dt_s, solver_iterations):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        ev = Evaluator(body, scene, dt_s, solver_iterations)
        conn.send(("ready", None))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            cmd, arg = conn.recv()
        except EOFError:
            break
        try:
            if cmd == "ctx":
                ev.set_context(arg)
                conn.send(("ok", None))
            elif cmd == "eval":
                conn.send(("ok", ev.evaluate(arg)))
            elif cmd == "detail":
                conn.send(("ok", ev.detail(arg)))
            elif cmd == "stop":
                break
        except Exception:
            conn.send(("error", traceback.format_exc()))
    ev.close()


class WorkerError(RuntimeError):
    pass


class LocalExecutor:
    """N worker processes with pipes; spawn start method (safe inside a threaded server)."""

    def __init__(self, body: Body, scene: dict | None, dt_s: float, n_workers: int | None = None, solver_iterations: int = 10):
        self.n_workers = n_workers or default_workers()
        ctx = mp.get_context("spawn")
        self.conns, self.procs = [], []
        for _ in range(self.n_workers):
            a, b = ctx.Pipe()
            p = ctx.Process(target=_worker_main, args=(b, body, scene, dt_s, solver_iterations), daemon=True)
            p.start()
            self.conns.append(a)
            self.procs.append(p)
        for c in self.conns:
            self._recv(c)

    def _recv(self, conn):
        try:
            status, payload = conn.recv()
        except EOFError:
            raise WorkerError("a rollout worker process died; see its output above") from None
        if status == "error":
            raise WorkerError(f"rollout worker failed:\n{payload}")
        return payload

    def set_context(self, ctx: WindowContext) -> None:
        for c in self.conns:
            c.send(("ctx", ctx))
        for c in self.conns:
            self._recv(c)

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X)
        chunks = np.array_split(np.arange(len(X)), self.n_workers)
        used = [(c, idx) for c, idx in zip(self.conns, chunks) if len(idx)]
        for c, idx in used:
            c.send(("eval", X[idx]))
        out = np.empty(len(X))
        for c, idx in used:
            out[idx] = self._recv(c)
        return out

    def detail(self, x: np.ndarray):
        self.conns[0].send(("detail", np.asarray(x)))
        return self._recv(self.conns[0])

    def close(self) -> None:
        for c in self.conns:
            try:
                c.send(("stop", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
        self.conns, self.procs = [], []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
