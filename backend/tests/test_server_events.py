"""The event stream keeps to shared/schemas/events.schema.json, the clients' definition of it (the
studio's TypeScript is generated from it): the job kinds, states and event types there are the job
runner's, and every event of a small real run (each type: a kinematic and a physics job, one cancelled
while queued, one failing, one interrupted and resumed) validates against it."""

from __future__ import annotations

import jsonschema
import pytest
from server_fixtures import clip, make_app, parse_sse, wait_job

from physmotion.io.schema import load_shared
from physmotion.server import jobs

SCHEMA = load_shared("schemas/events.schema.json")
DEFS = {k: v for k, v in SCHEMA.items() if k != "oneOf"}  # the schema's $defs, with no top-level rule


def enum(name: str) -> tuple:
    return tuple(SCHEMA["$defs"][name]["enum"])


def test_the_schema_lists_the_servers_kinds_states_and_event_types():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    assert enum("job_kind") == jobs.KINDS
    assert enum("job_state") == jobs.STATES
    assert enum("active_job_state") == jobs.ACTIVE
    assert enum("terminal_job_state") == jobs.TERMINAL
    assert enum("resumable_job_state") == jobs.RESUMABLE
    assert set(jobs.ACTIVE) | set(jobs.TERMINAL) == set(jobs.STATES) and not set(jobs.ACTIVE) & set(jobs.TERMINAL)
    assert enum("event_type") == jobs.EVENTS
    assert tuple(m["properties"]["event"]["const"] for m in SCHEMA["oneOf"]) == jobs.EVENTS


@pytest.fixture(scope="module")
def events(tmp_path_factory):
    """Every event of a project's jobs: kinematic and physics done, one cancelled while queued, a range
    job that fails, the kinematic job interrupted (as after a restart) and resumed."""
    app = make_app(tmp_path_factory.mktemp("events"))
    client = app.test_client()
    runner = app.extensions["physmotion.jobs"]
    try:
        pid = client.post("/api/projects", json={"name": "walk", "detections": clip(14)}).json["id"]
        kin = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
        phys = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics"}).json["id"]
        queued = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
        assert client.post(f"/api/projects/{pid}/jobs/{queued}/cancel").status_code == 202
        for jid, state in ((kin, "done"), (phys, "done"), (queued, "cancelled")):
            assert wait_job(client, pid, jid)["state"] == state

        v = client.get(f"/api/projects/{pid}/settings").json
        changed = {**v["settings"], "window_frames": 10}  # the stored controls no longer fit: a range job fails
        client.put(f"/api/projects/{pid}/settings", json=changed, headers={"If-Match": f'"{v["version"]}"'})
        failing = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics", "frames": [6, 9]}).json["id"]
        assert wait_job(client, pid, failing)["state"] == "failed"

        from physmotion.server import db as sdb

        with app.app_context():
            sdb.get_db().execute("UPDATE jobs SET state='running' WHERE id=?", (kin,))
        runner.recover()  # as on a start after the server died while it ran
        assert client.get(f"/api/projects/{pid}/jobs/{kin}").json["state"] == "interrupted"
        assert client.post(f"/api/projects/{pid}/jobs/{kin}/resume").status_code == 202
        assert wait_job(client, pid, kin)["state"] == "done"

        out = []
        for jid in (kin, phys, queued, failing):
            out += parse_sse(client.get(f"/api/projects/{pid}/events?job={jid}").get_data(as_text=True))
        return out
    finally:
        runner.stop()


def test_every_event_of_a_run_matches_the_schema(events):
    validator = jsonschema.Draft202012Validator(SCHEMA)
    for ev in events:
        errors = [f"{list(e.absolute_path)}: {e.message}" for e in validator.iter_errors(ev)]
        if errors:  # name the problem in the event's own definition, not just "not valid under any of oneOf"
            i = jobs.EVENTS.index(ev["event"]) if ev["event"] in jobs.EVENTS else None
            own_schema = DEFS | (SCHEMA["oneOf"][i] if i is not None else {})
            own = [e.message for e in jsonschema.Draft202012Validator(own_schema).iter_errors(ev)]
            pytest.fail(f"{ev['event']} event {ev['data']} does not match events.schema.json: {own or errors}")
    assert {e["event"] for e in events} == set(jobs.EVENTS), "the run should send every type of event"
    assert any(e["event"] == "queued" and e["data"].get("resumed") for e in events)
    assert any(e["event"] == "progress" and "best_loss" in e["data"] for e in events)
