"""docker-compose.yml and deploy/Dockerfile, checked without Docker: services, profiles, commands,
volumes, and that the Ray commands it runs are the ones test_cluster.py starts for real."""
import re
import shlex
import sys
from pathlib import Path

import pytest

import yaml  # noqa: E402  (test extra; a missing install must fail, not skip)

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _cmd(svc) -> str:
    c = svc["command"]
    if isinstance(c, list) and c[:2] == ["sh", "-c"]:
        c = c[2]
    elif isinstance(c, list):
        c = shlex.join(c)
    return c.replace("$$", "$")  # compose's escape for a literal $ (left to the container's shell)


def _interpolate(s: str, env: dict) -> str:
    """Compose's ${VAR:-default} substitution (the forms this file uses)."""
    return re.sub(r"\$\{(\w+)(?::-([^}]*))?\}", lambda m: env.get(m.group(1), m.group(2) or ""), s)


def test_services_and_profiles(compose):
    s = compose["services"]
    assert set(s) == {"studio", "ray-head", "ray-worker"}
    assert "profiles" not in s["studio"]  # plain `docker compose up` runs the studio alone
    assert s["ray-head"]["profiles"] == ["cluster"] and s["ray-worker"]["profiles"] == ["cluster"]
    for name in s:
        assert s[name]["build"] == {"context": ".", "dockerfile": "deploy/Dockerfile"}  # one image everywhere
        assert s[name]["image"] == "physmotion:latest"
    assert s["ray-worker"]["deploy"]["replicas"] >= 1
    assert "container_name" not in s["ray-worker"] and "ports" not in s["ray-worker"]  # --scale ray-worker=N works
    assert s["ray-worker"]["depends_on"] == ["ray-head"]
    assert s["studio"]["depends_on"]["ray-head"]["required"] is False


def test_studio_runs_gunicorn_with_a_data_volume(compose):
    st = compose["services"]["studio"]
    cmd = st["command"]
    assert cmd[:3] == ["gunicorn", "-c", "deploy/gunicorn.conf.py"]
    assert (ROOT / "deploy" / "gunicorn.conf.py").is_file()
    assert cmd[3].startswith("physmotion.server:create_app(")
    env = st["environment"]
    assert env["PHYSMOTION_DATA"] == "/data" and env["PHYSMOTION_BIND"] == "0.0.0.0:8000"
    assert st["ports"] == ["8000:8000"]
    assert "physmotion-data:/data" in st["volumes"] and "physmotion-data" in compose["volumes"]
    # executor and Ray address come from the environment of `docker compose`
    assert _interpolate(cmd[3], {}) == "physmotion.server:create_app({'EXECUTOR': 'local'})"
    on = {"PHYSMOTION_EXECUTOR": "ray", "RAY_ADDRESS": "ray-head:6379"}
    assert _interpolate(cmd[3], on) == "physmotion.server:create_app({'EXECUTOR': 'ray'})"
    assert _interpolate(env["RAY_ADDRESS"], on) == "ray-head:6379" and _interpolate(env["RAY_ADDRESS"], {}) == ""


def test_the_factory_call_gunicorn_gets_builds_a_ray_studio(compose, tmp_path):
    from gunicorn.util import import_app
    call = _interpolate(compose["services"]["studio"]["command"][3], {"PHYSMOTION_EXECUTOR": "ray"})
    call = call.replace("})", f", 'DATA_DIR': {str(tmp_path)!r}, 'START_JOBS': False}})")
    app = import_app(call)
    assert app.config["EXECUTOR"] == "ray"


def test_ray_commands_are_the_ones_test_cluster_starts(compose):
    from test_cluster import HEAD_CMD, WORKER_CMD
    s = compose["services"]
    ip = "$(hostname -i)"
    assert _cmd(s["ray-head"]) == HEAD_CMD.format(ip=ip, port=6379, cpus="${RAY_HEAD_CPUS:-1}")
    assert _cmd(s["ray-worker"]) == WORKER_CMD.format(head="ray-head", port=6379, ip=ip, cpus="${RAY_WORKER_CPUS:-1}")
    for name in ("ray-head", "ray-worker"):
        c = _interpolate(_cmd(s[name]), {})
        assert "--block" in c  # foreground: the container lives as long as the node
        assert s[name]["environment"]["RAY_USAGE_STATS_ENABLED"] == "0"
    assert "--include-dashboard=false" in _cmd(s["ray-head"])


def test_dockerfile_installs_the_cluster_extra_and_copies_what_it_needs():
    d = (ROOT / "deploy" / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11", d, re.M)
    assert 'pip install "./backend[detect,server,cluster]"' in d
    for line in re.findall(r"^COPY (\S+) ", d, re.M):
        assert (ROOT / line).exists(), line
    assert 'CMD ["gunicorn", "-c", "deploy/gunicorn.conf.py", "physmotion.server:create_app()"]' in d
