"""The job runner: detect, kinematic and physics jobs run by threads inside the server process
(the rollouts in the engine's worker pool). One running job per project, the rest queued in
order; cancel; progress and results as events in the database, which the streams replay.

States: queued -> running -> done | failed | cancelled; a job that was running when the server
died is marked `interrupted` on start and can be resumed: a physics job then continues after its
last finished window (each one is written atomically as it arrives, so a kill -9 loses none).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

import numpy as np
from flask import Flask

from ..io.result import track_dict
from ..physics.optimize import Cancelled
from . import db, pipeline, storage

log = logging.getLogger("physmotion.server.jobs")
# The job kinds, states and event types, as shared/schemas/events.schema.json lists them for the
# clients (tests/test_server_events.py checks that they agree, and that the events emitted match it).
KINDS = ("detect", "kinematic", "physics")
STATES = ("queued", "running", "done", "failed", "cancelled", "interrupted")
ACTIVE = ("queued", "running")  # not ended
TERMINAL = ("done", "failed", "cancelled", "interrupted")  # ended: the final event is the job's last
RESUMABLE = ("interrupted", "failed", "cancelled")
EVENTS = ("queued", "started", "progress", "window", "done", "failed", "cancelled", "interrupted")


class JobRunner:
    """Owns the job threads of one app. Started by init_app, stopped by stop()."""

    def __init__(self, app: Flask):
        self.config = app.config
        self.root = Path(app.config["DATA_DIR"])
        self.db_path = app.config["DATABASE"]
        self.cache = pipeline.ReconstructionCache()
        self.lock = threading.Condition()
        self.events = threading.Condition()  # notified on every new event (the streams wait on it)
        self.cancels: dict[str, threading.Event] = {}
        self.busy: set[str] = set()  # projects with a running job
        self.stopping = False
        self.threads: list[threading.Thread] = []
        self.listeners: list = []  # callables(project id) told of every new event (the evented streams)

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> None:
        self.recover()
        for i in range(int(self.config["JOB_THREADS"])):
            t = threading.Thread(target=self._loop, name=f"physmotion-job-{i}", daemon=True)
            t.start()
            self.threads.append(t)

    def stop(self, timeout: float = 10.0) -> None:
        """Cancel what runs, stop the threads (tests; a server just exits)."""
        with self.lock:
            self.stopping = True
            for ev in self.cancels.values():
                ev.set()
            self.lock.notify_all()
        for t in self.threads:
            t.join(timeout)

    def recover(self) -> None:
        """Jobs that were running when the process died are interrupted (resumable)."""
        conn = db.connect(self.db_path)
        try:
            for row in conn.execute("SELECT id, project_id FROM jobs WHERE state='running'").fetchall():
                pid, jid = row["project_id"], row["id"]
                n = len(storage.list_windows(pid, jid, self.root))
                data = {
                    "state": "interrupted",
                    "windows_finished": n,
                    "message": f"the server stopped while this job ran; {n} finished windows are kept; "
                    f"POST /api/projects/{pid}/jobs/{jid}/resume continues after the last one",
                }
                self._transition(
                    conn, pid, jid, ("running",), {"state": "interrupted", "finished": db.now()}, ("interrupted", data)
                )
        finally:
            conn.close()

    # --- requests ----------------------------------------------------------------------------------
    def submit(self, conn, pid: str, kind: str, params: dict) -> str:
        jid = storage.new_id()
        conn.execute(
            "INSERT INTO jobs (id, project_id, kind, state, params, created) VALUES (?,?,?,?,?,?)",
            (jid, pid, kind, "queued", json.dumps(params), db.now()),
        )
        self._emit(conn, pid, jid, "queued", {"state": "queued", "kind": kind})
        with self.lock:
            self.lock.notify_all()
        return jid

    def cancel(self, conn, job: dict) -> bool:
        """Cancel a queued job at once, or ask a running one to stop; False when it is neither (any more)."""
        with self.lock:
            queued = self._transition(
                conn,
                job["project_id"],
                job["id"],
                ("queued",),
                {"state": "cancelled", "finished": db.now()},
                ("cancelled", {"state": "cancelled", "windows_finished": 0}),
            )
            if queued:
                return True
            ev = self.cancels.get(job["id"])
            if ev is not None:
                ev.set()
            return ev is not None

    def resume(self, conn, job: dict) -> bool:
        """Queue a stopped job again; False when another request resumed it first (or it is not stopped)."""
        ok = self._transition(
            conn,
            job["project_id"],
            job["id"],
            RESUMABLE,
            {"state": "queued", "error": None, "finished": None},
            ("queued", {"state": "queued", "kind": job["kind"], "resumed": True}),
        )
        if ok:
            with self.lock:
                self.lock.notify_all()
        return ok

    def _transition(self, conn, pid: str, jid: str, from_states: tuple, sets: dict, event: tuple | None) -> bool:
        """db.transition with the event (type, data) logged with it; the streams are woken when it happened."""
        ok = db.transition(conn, jid, from_states, sets, (pid, jid, *event) if event else None)
        if ok and event:
            self._notify(pid)
        return ok

    # --- the loop ------------------------------------------------------------------------------
    def _next(self, conn):
        rows = conn.execute("SELECT * FROM jobs WHERE state='queued' ORDER BY created").fetchall()
        for row in rows:
            if row["project_id"] not in self.busy:
                return row
        return None

    def _loop(self) -> None:
        conn = db.connect(self.db_path)
        try:
            while True:
                with self.lock:
                    if self.stopping:
                        return
                    row = self._next(conn)
                    if row is None:
                        self.lock.wait(1.0)
                        continue
                    if not db.transition(conn, row["id"], ("queued",), {"state": "running", "started": db.now()}):
                        continue  # cancelled since it was read
                    self.busy.add(row["project_id"])
                    self.cancels[row["id"]] = threading.Event()
                try:
                    self._run(conn, db.job_dict(row))
                finally:
                    with self.lock:
                        self.busy.discard(row["project_id"])
                        self.cancels.pop(row["id"], None)
                        self.lock.notify_all()
        finally:
            conn.close()

    def _run(self, conn, job: dict) -> None:
        pid, jid = job["project_id"], job["id"]
        self._emit(conn, pid, jid, "started", {"state": "running", "kind": job["kind"]})
        run = {"detect": self._detect, "kinematic": self._kinematic, "physics": self._physics}[job["kind"]]
        try:
            extra = run(conn, job, self.cancels[jid]) or {}
        except Cancelled:
            n = len(storage.list_windows(pid, jid, self.root))
            self._finish(conn, job, "cancelled", None, {"windows_finished": n})
        except Exception as e:  # the job failed; the server goes on
            if self.stopping:
                return
            log.exception("job %s (%s) failed", jid, job["kind"])
            self._finish(conn, job, "failed", self._public_error(e), {})
        else:
            self._finish(conn, job, "done", None, extra)

    def _public_error(self, e: Exception) -> str:
        """The job's error as the API shows it: the data directory's path is not told."""
        return f"{type(e).__name__}: {e}".replace(str(self.root), "DATA_DIR")[:2000]

    def _finish(self, conn, job: dict, state: str, error: str | None, data: dict) -> None:
        self._transition(
            conn,
            job["project_id"],
            job["id"],
            ("running",),
            {"state": state, "error": error, "finished": db.now()},
            (state, {"state": state, "error": error, **data}),
        )

    def _emit(self, conn, pid: str, jid: str | None, type_: str, data: dict) -> int:
        eid = db.add_event(conn, pid, jid, type_, data)
        self._notify(pid)
        return eid

    def _notify(self, pid: str) -> None:
        """Wake the streams: the threads waiting on `events`, and each listener (called with the project)."""
        with self.events:
            self.events.notify_all()
        for listener in list(self.listeners):
            listener(pid)

    def _progress(self, conn, job: dict):
        """on_progress callback: stores the job's progress and emits at most every PROGRESS_INTERVAL_S."""
        last = [0.0]
        interval = float(self.config["PROGRESS_INTERVAL_S"])

        def on_progress(p: dict) -> None:
            p = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in p.items()}
            t = time.time()
            if t - last[0] < interval and p.get("iteration") != p.get("iterations"):
                return
            last[0] = t
            conn.execute("UPDATE jobs SET progress=? WHERE id=?", (json.dumps(p), job["id"]))
            self._emit(conn, job["project_id"], job["id"], "progress", p)

        return on_progress

    # --- the jobs ----------------------------------------------------------------------------
    def _detections_path(self, pid: str) -> Path:
        p = storage.project_dir(pid, self.root) / "detections.json"
        if not p.exists():
            raise ValueError(
                'the project has no detections yet; run a detect job first (POST .../jobs {"kind": "detect"})'
            )
        return p

    def _detect(self, conn, job: dict, cancel: threading.Event) -> dict:
        from ..video.detect import detect_video  # optional install group `detect`

        pid = job["project_id"]
        row = conn.execute("SELECT video_file FROM projects WHERE id=?", (pid,)).fetchone()
        if row is None or not row["video_file"]:
            raise ValueError("the project has no video; it was created from a detections file")
        video = storage.project_dir(pid, self.root) / row["video_file"]
        on_progress = self._progress(conn, job)

        def progress(done: int, total: int) -> None:
            if cancel.is_set():
                raise Cancelled("detection cancelled")
            on_progress({"frames_done": int(done), "frames_total": int(total), "iteration": done, "iterations": total})

        subject = job["params"].get("subject")  # {frame, x, y}, checked when the job was started; else the first person
        det = detect_video(
            str(video),
            progress=progress,
            max_frames=self.config["DETECT_MAX_FRAMES"],
            subject=None if subject is None else (subject["x"], subject["y"]),
            subject_frame=0 if subject is None else subject["frame"],
        )
        storage.write_json(storage.project_dir(pid, self.root) / "detections.json", det)
        self.cache.drop(pid)
        return {"frames": len(det["frames"])}

    def _snapshot(self, job: dict):
        p = job["params"]
        return p.get("scene"), p.get("body"), p.get("settings") or {}

    def _reconstruction(self, job: dict):
        """The project's cached kinematic reconstruction for the job's detections and ground."""
        pid = job["project_id"]
        return self.cache.get(
            pid, self._detections_path(pid), job["params"].get("ground") or None, job["params"].get("settings")
        )

    def _kinematic(self, conn, job: dict, cancel: threading.Event) -> dict:
        pid = job["project_id"]
        scene, body, settings = self._snapshot(job)
        rec = pipeline.prepared(self._reconstruction(job), scene, body)
        result = rec.result(
            pipeline.optimize_config(settings), [], budget=settings.get("budget", pipeline.DEFAULT_BUDGET)
        )
        storage.write_json(storage.project_dir(pid, self.root) / "kinematic.json", result)
        return {"frames": len(result["tracks"]["kinematic"]["joints_world"])}

    def _physics(self, conn, job: dict, cancel: threading.Event) -> dict:
        """Optimize all windows (or those of a frame range), each persisted as it finishes;
        a resumed job starts after its last window file."""
        pid, jid = job["project_id"], job["id"]
        scene, body, settings = self._snapshot(job)
        cfg = pipeline.optimize_config(settings)
        rec = pipeline.prepared(self._reconstruction(job), scene, body)
        plan = rec.plan(cfg)
        index = {s: i for i, (s, _, _) in enumerate(plan)}
        frames = job["params"].get("frames")
        done = [pipeline.window_result(storage.read_json(p)) for p in storage.list_windows(pid, jid, self.root)]
        base, after = self._range_start(rec, cfg, plan, job) if frames else ({}, None)
        if done:
            after = done[-1].handover

        sent = {w.start for w in done}  # windows whose event went out (a resumed job's, before it stopped)

        def on_window(w) -> None:
            if w.restart is not None and done and done[-1].keep_end == w.start:
                # a resumed job's first window was optimized again from the kinematic state at its start
                # (OptimizeConfig.reanchor_retry): the stored window before it now hands over that state
                done[-1].handover = w.restart
                on_window(done[-1])
            w.index = index[w.start]
            doc = pipeline.window_doc(rec, w)
            storage.write_json(storage.window_path(pid, jid, w.start, self.root), doc)
            # a window sent before is sent again (revised) when the next one was re-optimized from the
            # kinematic state: its file now holds the new handover; its frames are unchanged
            self._emit(conn, pid, jid, "window", window_event(pid, jid, doc, len(plan)) | {"revised": w.start in sent})
            sent.add(w.start)

        new = pipeline.optimize(
            rec,
            cfg,
            executor=self.config["EXECUTOR"],
            workers=self.config["WORKERS"],
            on_progress=self._progress(conn, job),
            on_window=on_window,
            cancel=cancel,
            frames=tuple(frames) if frames else None,
            warm=dict(base) if frames else None,
            after=after,
        )
        optimized = done + new
        windows = self._merge(rec, cfg, base, optimized) if frames else optimized
        self._store_physics(conn, job, rec, cfg, windows, settings)
        return {"windows": len(windows), "windows_optimized": len(optimized)}

    def _range_start(self, rec, cfg, plan, job: dict):
        """(stored controls, handover before the range): the stored controls replayed under the
        job's scene and body up to the first window of the range."""
        frames = job["params"]["frames"]
        base = self._base_controls(job["project_id"], job)
        first = next((s for s, _, k in plan if k > frames[0] and s < frames[1]), None)
        before = [w for w in rec.replay(cfg, base) if first is not None and w.start < first]
        return base, (before[-1].handover if before else None)

    @staticmethod
    def _merge(rec, cfg, base: dict, optimized: list) -> list:
        """All windows with the range's new controls and the stored ones elsewhere, replayed so
        that the windows after the range start from the range's new end state."""
        controls = {**base, **{w.start: w.x for w in optimized}}
        mine = {w.start: w for w in optimized}
        return [mine.get(w.start, w) for w in rec.replay(cfg, controls)]

    def _store_physics(self, conn, job: dict, rec, cfg, windows: list, settings: dict) -> None:
        pid, jid = job["project_id"], job["id"]
        result = rec.result(
            cfg, windows, budget=settings.get("budget", pipeline.DEFAULT_BUDGET), executor=self.config["EXECUTOR"]
        )
        d = storage.job_dir(pid, jid, self.root)
        storage.write_json(d / "controls.json", {str(w.start): [float(v) for v in w.x] for w in windows})
        storage.write_json(d / "result.json", result)
        conn.execute("UPDATE projects SET physics_job=?, updated=? WHERE id=?", (jid, db.now(), pid))

    def _base_controls(self, pid: str, job: dict) -> dict:
        """Stored controls {window start: params} of the job this range job re-optimizes."""
        base = job["params"].get("base_job")
        if not base:
            return {}
        path = storage.job_dir(pid, base, self.root) / "controls.json"
        if not path.exists():
            return {}
        return {int(k): np.asarray(v, dtype=float) for k, v in storage.read_json(path).items()}


def window_event(pid: str, jid: str, doc: dict, n_windows: int | None) -> dict:
    """The `window` event: where to fetch that window's kept frames as binary float arrays."""
    base = f"/api/projects/{pid}/jobs/{jid}/windows/{doc['start']}"
    n = len(doc["frames"])
    shapes = {
        "joints_world": [n, len(doc["joints_world"][0]), 3],
        "base_pos": [n, 3],
        "base_quat": [n, 4],
        "joint_quat": [n, len(doc["record"]["joint_quat"][0]), 4],
    }
    return {
        "window": doc["index"],
        "n_windows": n_windows,
        "start": doc["start"],
        "end": doc["end"],
        "keep_end": doc["keep_end"],
        "frames": [doc["frames"][0], doc["frames"][-1]],
        "loss": doc["record"]["loss"],
        "evaluations": doc["evaluations"],
        "href": base,
        "arrays": {k: {"dtype": "float32", "shape": s, "href": f"{base}/{k}.bin"} for k, s in shapes.items()},
    }


def replay_track(rec, cfg, controls: dict) -> tuple[dict, list]:
    """Simulate stored controls under rec's scene and body: (track dict as in the result, windows)."""
    windows = rec.replay(cfg, controls)
    arr = rec.physics_arrays(windows)
    track, _, _ = track_dict(
        rec.body,
        arr["root_pos"],
        arr["root_R"],
        arr["joint_rotvec"],
        rec.prob.T_cam_world,
        frames=arr["frames"],
        contacts=arr["contacts"],
    )
    return track, windows


def init_app(app: Flask) -> None:
    runner = JobRunner(app)
    app.extensions["physmotion.jobs"] = runner
    if app.config["START_JOBS"]:
        runner.start()
