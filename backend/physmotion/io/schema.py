"""The project's shared/ folder: the skeleton definition and the JSON Schemas of every file.

One source of truth: the back end loads these files, it never restates them.
"""

from __future__ import annotations

import functools
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
from referencing import Registry, Resource


class SchemaError(ValueError):
    """A file does not match its schema. `field` is a JSON path like frames[3].keypoints."""

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


def shared_dir() -> Path:
    """The project's shared/ folder (override with PHYSMOTION_SHARED)."""
    env = os.environ.get("PHYSMOTION_SHARED")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        cand = parent / "shared" / "skeleton.json"
        if cand.exists():
            return cand.parent
    raise FileNotFoundError("cannot find the project's shared/ folder; set PHYSMOTION_SHARED")


@functools.lru_cache(maxsize=None)
def load_shared(name: str) -> dict:
    return json.loads((shared_dir() / name).read_text())


@functools.lru_cache(maxsize=None)
def _registry() -> Registry:
    resources = []
    for path in sorted((shared_dir() / "schemas").glob("*.schema.json")):
        doc = json.loads(path.read_text())
        res = Resource.from_contents(doc)
        resources.append((path.name, res))
        resources.append((doc["$id"], res))
    return Registry().with_resources(resources)


SCHEMA_FILES = {
    "detections": "detections.schema.json",
    "ground": "ground.schema.json",
    "scene": "scene.schema.json",
    "result": "result.schema.json",
}


def _path_str(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def validate(kind: str, doc: Any) -> None:
    """Validate `doc` against shared/schemas/<kind>.schema.json; raise SchemaError naming the field."""
    schema = load_shared(f"schemas/{SCHEMA_FILES[kind]}")
    validator = jsonschema.Draft202012Validator(schema, registry=_registry())
    errors = sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        field = _path_str(e.absolute_path)
        more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
        raise SchemaError(f"{kind} file: {field}: {e.message}{more}", field=field)


def check_finite(doc: Any, path: str = "") -> None:
    """JSON from Python may carry NaN/Infinity, which the schema cannot catch."""
    if isinstance(doc, float) and not math.isfinite(doc):
        raise SchemaError(
            f"{path or '(value)'}: {doc} is not a finite number; "
            "replace it by a number (or score 0 for a missing keypoint)",
            field=path,
        )
    if isinstance(doc, dict):
        for k, v in doc.items():
            check_finite(v, f"{path}.{k}" if path else k)
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            check_finite(v, f"{path}[{i}]")


def read_json(path: str | os.PathLike, kind: str) -> dict:
    """Read and validate one of our files; errors say which file and field."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SchemaError(f"{p}: no such file") from None
    except UnicodeDecodeError:
        raise SchemaError(f"{p}: not a text file; expected a {kind} JSON file") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise SchemaError(
            f"{p}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno}); expected a {kind} file"
        ) from None
    check_finite(doc)
    try:
        validate(kind, doc)
    except SchemaError as e:
        raise SchemaError(f"{p}: {e}", field=e.field) from None
    return doc


def to_plain(x, decimals: int | None = None):
    """numpy arrays and scalars (nested in dicts, lists, tuples) -> plain JSON values, arrays
    rounded to `decimals` when given."""
    if isinstance(x, dict):
        return {str(k): to_plain(v, decimals) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_plain(v, decimals) for v in x]
    if isinstance(x, np.ndarray):
        return (np.round(x, decimals) if decimals is not None else x).tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def write_atomic(path: str | os.PathLike, chunks) -> int:
    """Write byte chunks to a temporary file beside `path`, fsync, then rename: readers see the old
    file or the whole new one, never half of it (a crash or kill -9 leaves no partial file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    size = 0
    try:
        with os.fdopen(fd, "wb") as f:
            for chunk in [chunks] if isinstance(chunks, (bytes, bytearray)) else chunks:
                f.write(chunk)
                size += len(chunk)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; these are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return size


def write_json_atomic(path: str | os.PathLike, doc) -> None:
    write_atomic(path, json.dumps(doc, separators=(",", ":")).encode())
