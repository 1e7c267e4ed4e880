"""Where rollouts run. Every executor wraps the same `rollout.Evaluator`.

- `InlineExecutor`: in this process (tests, tiny jobs).
- `LocalExecutor`: N warm worker processes (default: one per core). Each builds its physics world
  once; a window's context is broadcast once, then each CMA-ES generation is split into N equal
  chunks. Results do not depend on N (every rollout restores the same saved state).
- `RayExecutor` (physmotion.physics.executors.cluster): the same protocol on Ray actors.

The protocol is `Executor` (one window at a time: what optimize_windows uses) and `MultiWindowExecutor`
(several windows in one batch: parallel segments, physmotion.physics.segments); all three satisfy both.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from typing import Protocol, runtime_checkable

import numpy as np

from ...body.model import Body
from ..rollout import Evaluator, WindowContext, WindowRecord


@runtime_checkable
class Executor(Protocol):
    """Where one window's rollouts run: its context is set once, then batches of control parameters are
    rolled out from the window's saved start state (results do not depend on n_workers)."""

    n_workers: int
    """Rollouts that run at once (1 in this process)."""

    def set_context(self, ctx: WindowContext) -> None:
        """The window the following calls roll out."""

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        """(B, n_params) -> (B,) losses."""

    def residuals(self, X: np.ndarray) -> list:
        """(B, n_params) -> B residual vectors whose squares sum to the losses (None where a rollout diverged),
        for the least-squares optimizer."""

    def detail(self, x: np.ndarray) -> WindowRecord:
        """One rollout again, with full states and contacts at every recorded frame."""

    def close(self) -> None:
        """Release the workers and their physics clients."""


@runtime_checkable
class MultiWindowExecutor(Executor, Protocol):
    """Several windows' rollouts in one batch (parallel segments), windows named by a key."""

    def set_contexts(self, table: dict) -> None:
        """{key: WindowContext}: the windows the following calls roll out."""

    def evaluate_many(self, items: list) -> list:
        """[(key, X), ...] -> [(B_i,) losses, ...]: all rows in one batch, split evenly over the workers."""

    def detail_many(self, items: list) -> list:
        """[(key, x), ...] -> [WindowRecord, ...]."""


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


class MultiEvaluator:
    """Several windows' contexts in one warm `Evaluator` (parallel segments): a table by key, and
    batches whose rows belong to any of them. Moving to another window's rows re-applies its
    context (set_state + save: well under a millisecond), so every rollout still starts from its
    window's saved state."""

    def __init__(self, ev: Evaluator):
        self.ev, self.table, self.current = ev, {}, None

    def set_contexts(self, table: dict) -> None:
        self.table, self.current = dict(table), None

    def _use(self, key) -> None:
        if key != self.current:
            self.ev.set_context(self.table[key])
            self.current = key

    def _each(self, items, method) -> list:
        out = []
        for key, x in items:
            self._use(key)
            out.append(method(np.asarray(x)))
        return out

    def evaluate(self, groups) -> list:
        """[(key, X)] -> [losses] in the same order."""
        return self._each(groups, self.ev.evaluate)

    def detail(self, items) -> list:
        """[(key, x)] -> [WindowRecord] in the same order."""
        return self._each(items, self.ev.detail)


def split_groups(items, n_workers: int) -> list:
    """[(key, X)] -> per worker [(group index, key, row indices)]: all rows of all groups in one
    batch, cut into n_workers equal contiguous chunks (like `evaluate`'s chunks of one window)."""
    rows = [(g, r) for g, (_, X) in enumerate(items) for r in range(len(X))]
    out = []
    for chunk in np.array_split(np.arange(len(rows)), n_workers):
        parts: list = []
        for i in chunk:
            g, r = rows[i]
            if parts and parts[-1][0] == g:
                parts[-1][2].append(r)
            else:
                parts.append((g, items[g][0], [r]))
        out.append(parts)
    return out


class InlineExecutor:
    def __init__(self, body: Body, scene: dict | None, dt_s: float, solver_iterations: int = 10):
        self.ev = Evaluator(body, scene, dt_s, solver_iterations)
        self.multi = MultiEvaluator(self.ev)
        self.n_workers = 1

    def set_context(self, ctx: WindowContext) -> None:
        self.multi.current = None
        self.ev.set_context(ctx)

    def set_contexts(self, table: dict) -> None:
        self.multi.set_contexts(table)

    def evaluate_many(self, items) -> list:
        return self.multi.evaluate([(k, np.asarray(X)) for k, X in items])

    def detail_many(self, items) -> list:
        return self.multi.detail(items)

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        return self.ev.evaluate(np.asarray(X))

    def residuals(self, X: np.ndarray) -> list:
        return self.ev.residuals(np.asarray(X))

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
        multi = MultiEvaluator(ev)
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
                multi.current = None
                ev.set_context(arg)
                conn.send(("ok", None))
            elif cmd == "ctxs":
                multi.set_contexts(arg)
                conn.send(("ok", None))
            elif cmd == "many":
                conn.send(("ok", multi.evaluate(arg)))
            elif cmd == "details":
                conn.send(("ok", multi.detail(arg)))
            elif cmd == "eval":
                conn.send(("ok", ev.evaluate(arg)))
            elif cmd == "res":
                conn.send(("ok", ev.residuals(arg)))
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

    def __init__(
        self, body: Body, scene: dict | None, dt_s: float, n_workers: int | None = None, solver_iterations: int = 10
    ):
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

    def residuals(self, X: np.ndarray) -> list:
        """(B, n_params) -> B residual vectors (None where a rollout diverged), split over the workers."""
        X = np.asarray(X)
        chunks = np.array_split(np.arange(len(X)), self.n_workers)
        used = [(c, idx) for c, idx in zip(self.conns, chunks) if len(idx)]
        for c, idx in used:
            c.send(("res", X[idx]))
        return [r for c, _ in used for r in self._recv(c)]

    def detail(self, x: np.ndarray):
        self.conns[0].send(("detail", np.asarray(x)))
        return self._recv(self.conns[0])

    def set_contexts(self, table: dict) -> None:
        for c in self.conns:
            c.send(("ctxs", table))
        for c in self.conns:
            self._recv(c)

    def evaluate_many(self, items) -> list:
        """Rows of several windows in one batch, split evenly over the workers."""
        items = [(k, np.asarray(X)) for k, X in items]
        plan = split_groups(items, self.n_workers)
        used = [(c, parts) for c, parts in zip(self.conns, plan) if parts]
        for c, parts in used:
            c.send(("many", [(key, items[g][1][rows]) for g, key, rows in parts]))
        out = [np.empty(len(X)) for _, X in items]
        for c, parts in used:
            for (g, _, rows), L in zip(parts, self._recv(c)):
                out[g][rows] = L
        return out

    def detail_many(self, items) -> list:
        """Detailed rollouts of several windows, spread over the workers."""
        items = list(items)
        used = [(c, list(range(i, len(items), self.n_workers))) for i, c in enumerate(self.conns)]
        used = [(c, idx) for c, idx in used if idx]
        for c, idx in used:
            c.send(("details", [items[i] for i in idx]))
        out = [None] * len(items)
        for c, idx in used:
            for i, rec in zip(idx, self._recv(c)):
                out[i] = rec
        return out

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
