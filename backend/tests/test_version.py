"""The version is written once, as [project] version in backend/pyproject.toml: the package reads it from its
installed metadata, and the studio's package.json (and its lock file) must carry the same."""

from __future__ import annotations

import json
import re
from importlib.metadata import version
from pathlib import Path

import pytest

import physmotion
from physmotion.cli import main

ROOT = Path(__file__).resolve().parents[2]


def _pyproject_version() -> str:
    text = (ROOT / "backend" / "pyproject.toml").read_text()  # no tomllib before Python 3.11
    project = text.split("\n[project]\n", 1)[1].split("\n[", 1)[0]
    return re.search(r'^version = "([^"]+)"$', project, re.M).group(1)


def test_the_package_reads_its_version_from_the_installed_metadata():
    assert physmotion.__version__ == version("physmotion") == _pyproject_version(), (
        "the installed metadata is older than backend/pyproject.toml: run scripts/setup"
    )


def test_the_studio_carries_the_same_version():
    package = json.loads((ROOT / "frontend" / "package.json").read_text())
    lock = json.loads((ROOT / "frontend" / "package-lock.json").read_text())
    want = _pyproject_version()
    assert package["version"] == want, f"frontend/package.json says {package['version']}, backend/pyproject.toml {want}"
    assert lock["version"] == lock["packages"][""]["version"] == want, "frontend/package-lock.json: run npm install"


def test_the_command_line_prints_it(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"physmotion {physmotion.__version__}"
