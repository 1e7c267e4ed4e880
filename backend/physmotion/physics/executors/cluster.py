"""Rollouts on Ray actors: the executor protocol of `physmotion.physics.executors.local`, for a cluster.

Each actor holds one warm `rollout.Evaluator` (its own physics client), exactly like a worker of
the local pool; a window's context is put in the object store once and sent to every actor, then
each CMA-ES generation is split into `n_workers` equal chunks, one per actor. Rollouts restore the
same saved state, so results equal the local pool's for a fixed seed.

Connection: `address` argument, else `RAY_ADDRESS`, else a local Ray started here
(`num_cpus=n_workers`, no dashboard, no usage stats; nothing is downloaded).

Fault tolerance: an actor that dies (its process killed, its node lost) is replaced by a new one,
the window's context is re-sent to it and its chunk is evaluated again; at most `max_retries`
replacements per call, then `WorkerError`. Errors raised by the rollout itself are not retried.
"""

from __future__ import annotations

import logging
import os

import numpy as np

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

import ray  # noqa: E402  (optional install group `cluster`)
from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError, WorkerCrashedError  # noqa: E402

from ...body.model import Body  # noqa: E402
from ..rollout import Evaluator, WindowContext  # noqa: E402
from .local import MultiEvaluator, WorkerError, split_groups  # noqa: E402

try:  # newer Ray: an actor that is temporarily unreachable
    from ray.exceptions import ActorUnavailableError as _Unavailable  # noqa: E402
except ImportError:  # pragma: no cover
    _Unavailable = RayActorError

log = logging.getLogger(__name__)

LOST = (RayActorError, WorkerCrashedError, _Unavailable)


class _RolloutActor:
    """One warm physics world (`Evaluator`) in a Ray worker process."""

    def __init__(self, body, scene, dt_s, solver_iterations):
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        self.ev = Evaluator(body, scene, dt_s, solver_iterations)
        self.multi = MultiEvaluator(self.ev)

    def ready(self):
        return os.getpid()

    def set_context(self, ctx):
        self.multi.current = None
        self.ev.set_context(ctx)
        return True

    def set_contexts(self, table):
        self.multi.set_contexts(table)
        return True

    def evaluate_many(self, groups):
        return self.multi.evaluate(groups)

    def detail_many(self, items):
        return self.multi.detail(items)

    def evaluate(self, X):
        return self.ev.evaluate(np.asarray(X))

    def residuals(self, X):
        return self.ev.residuals(np.asarray(X))

    def detail(self, x):
        return self.ev.detail(np.asarray(x))


def connect(n_cpus: int | None = None, address: str | None = None) -> bool:
    """Connect this process to Ray; True when a local Ray was started here (and should be shut down)."""
    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    common = dict(ignore_reinit_error=True, logging_level="warning", log_to_driver=False)
    if address:
        ray.init(address=address, **common)
        return False
    ray.init(address="local", num_cpus=n_cpus, include_dashboard=False, **common)  # never an existing one
    return True


class RayExecutor:
    def __init__(
        self,
        body: Body,
        scene: dict | None,
        dt_s: float,
        n_workers: int | None = None,
        solver_iterations: int = 10,
        address: str | None = None,
        max_retries: int = 3,
        start_timeout_s: float = 120.0,
    ):
        from .local import default_workers

        self.max_retries = max_retries
        self.start_timeout_s = start_timeout_s
        self.restarts = 0  # actors replaced so far (for tests and logs)
        n = n_workers or default_workers()
        self._started_ray = connect(n, address)
        cpus = int(ray.cluster_resources().get("CPU", n))
        if 1 <= cpus < n:  # never wait for actors the cluster has no CPU for (results do not depend on N)
            log.warning("Ray cluster has %d CPUs: using %d rollout actors instead of %d", cpus, cpus, n)
            n = cpus
        self.n_workers = n
        self._cls = ray.remote(num_cpus=1, max_restarts=0)(_RolloutActor)
        self._args = (body, scene, dt_s, solver_iterations)
        self._ctx_ref = None
        self._ctxs_ref = None  # the table of several windows' contexts (parallel segments)
        self.pids: list[int] = []
        self._after_submit = None  # test hook: called once tasks of a batch are in flight
        self.actors = [self._cls.remote(*self._args) for _ in range(self.n_workers)]
        try:
            self.pids = ray.get([a.ready.remote() for a in self.actors], timeout=start_timeout_s)  # process ids
        except GetTimeoutError:
            self.close()
            raise WorkerError(
                f"Ray rollout actors did not start within {start_timeout_s:.0f} s "
                f"(cluster resources: {ray.cluster_resources() if ray.is_initialized() else '?'})"
            ) from None
        except Exception:
            self.close()
            raise

    # -- helpers ---------------------------------------------------------------------------------
    def _replace(self, i: int) -> None:
        try:
            ray.kill(self.actors[i], no_restart=True)
        except Exception:
            pass
        a = self._cls.remote(*self._args)
        try:
            self.pids[i] = ray.get(a.ready.remote(), timeout=self.start_timeout_s)
        except GetTimeoutError:
            raise WorkerError(
                f"a replacement Ray rollout actor did not start within {self.start_timeout_s:.0f} s"
            ) from None
        if self._ctx_ref is not None:
            ray.get(a.set_context.remote(self._ctx_ref))
        if self._ctxs_ref is not None:
            ray.get(a.set_contexts.remote(self._ctxs_ref))
        self.actors[i] = a
        self.restarts += 1

    def _call(self, i: int, method: str, arg, ref=None):
        """Result of actor i's `method(arg)`; `ref` is the task already submitted, if any."""
        for attempt in range(self.max_retries + 1):
            try:
                if ref is None:
                    ref = getattr(self.actors[i], method).remote(arg)
                return ray.get(ref)
            except RayTaskError as e:  # the rollout raised: not a lost worker
                cause = e.as_instanceof_cause() if hasattr(e, "as_instanceof_cause") else e
                if isinstance(cause, LOST):
                    err = e
                else:
                    raise WorkerError(f"rollout actor failed:\n{e}") from None
            except LOST as e:
                err = e
            ref = None
            if attempt == self.max_retries:
                break
            try:
                self._replace(i)
            except LOST as e:
                err = e
        raise WorkerError(f"Ray actor {i} lost {self.max_retries + 1} times; giving up: {err}")

    # -- executor protocol -----------------------------------------------------------------------
    def set_context(self, ctx: WindowContext) -> None:
        self._ctx_ref = ray.put(ctx)
        refs = [a.set_context.remote(self._ctx_ref) for a in self.actors]
        for i, r in enumerate(refs):
            self._call(i, "set_context", self._ctx_ref, r)

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X)
        chunks = np.array_split(np.arange(len(X)), self.n_workers)
        used = [(i, idx) for i, idx in enumerate(chunks) if len(idx)]
        refs = [self.actors[i].evaluate.remote(X[idx]) for i, idx in used]
        if self._after_submit is not None:
            self._after_submit(self)
        out = np.empty(len(X))
        for (i, idx), r in zip(used, refs):
            out[idx] = self._call(i, "evaluate", X[idx], r)
        return out

    def residuals(self, X: np.ndarray) -> list:
        """(B, n_params) -> B residual vectors (None where a rollout diverged), split over the actors."""
        X = np.asarray(X)
        chunks = np.array_split(np.arange(len(X)), self.n_workers)
        used = [(i, idx) for i, idx in enumerate(chunks) if len(idx)]
        refs = [self.actors[i].residuals.remote(X[idx]) for i, idx in used]
        return [r for (i, idx), ref in zip(used, refs) for r in self._call(i, "residuals", X[idx], ref)]

    def detail(self, x: np.ndarray):
        return self._call(0, "detail", np.asarray(x))

    def set_contexts(self, table: dict) -> None:
        self._ctxs_ref = ray.put(table)
        refs = [a.set_contexts.remote(self._ctxs_ref) for a in self.actors]
        for i, r in enumerate(refs):
            self._call(i, "set_contexts", self._ctxs_ref, r)

    def evaluate_many(self, items) -> list:
        """Rows of several windows in one batch, split evenly over the actors."""
        items = [(k, np.asarray(X)) for k, X in items]
        plan = split_groups(items, self.n_workers)
        used = [
            (i, parts, [(key, items[g][1][rows]) for g, key, rows in parts]) for i, parts in enumerate(plan) if parts
        ]
        refs = [self.actors[i].evaluate_many.remote(arg) for i, _, arg in used]
        if self._after_submit is not None:
            self._after_submit(self)
        out = [np.empty(len(X)) for _, X in items]
        for (i, parts, arg), r in zip(used, refs):
            for (g, _, rows), L in zip(parts, self._call(i, "evaluate_many", arg, r)):
                out[g][rows] = L
        return out

    def detail_many(self, items) -> list:
        items = list(items)
        used = [(i, list(range(i, len(items), self.n_workers))) for i in range(self.n_workers)]
        used = [(i, idx, [items[j] for j in idx]) for i, idx in used if idx]
        refs = [self.actors[i].detail_many.remote(arg) for i, _, arg in used]
        out = [None] * len(items)
        for (i, idx, arg), r in zip(used, refs):
            for j, rec in zip(idx, self._call(i, "detail_many", arg, r)):
                out[j] = rec
        return out

    def close(self) -> None:
        for a in getattr(self, "actors", []):
            try:
                ray.kill(a, no_restart=True)
            except Exception:
                pass
        self.actors = []
        self._ctx_ref = self._ctxs_ref = None
        if getattr(self, "_started_ray", False) and ray.is_initialized():
            ray.shutdown()
        self._started_ray = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
