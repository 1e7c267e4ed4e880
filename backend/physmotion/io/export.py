"""Export a result's motion for other tools: BVH, glTF binary (GLB), CSV and JSON of joint positions.

Everything is read from the result file itself (physmotion.result/1): the body's link hierarchy and
rest offsets (`body.links`), and per frame of a track the root pose (`root_pos_world`,
`root_quat_world`, quaternions x, y, z, w) and the local joint rotations (`joint_rotvecs`, joint i
drives link i + 1). World coordinates: ground through the origin, +y up, metres.

A video cut into pieces by long gaps with no person (the result's `coverage.pieces`) has tracks that
skip the gaps' frames: CSV and JSON list the frames there are (with their frame numbers), GLB has one
animation per piece, BVH (one continuous motion) holds one piece: `piece` (0-based), by default the
longest.

    physmotion export result.json --format bvh|glb|csv|json -o FILE [--track physics|kinematic] [--piece K]
"""

from __future__ import annotations

import io
import json
import struct
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

FORMATS = ("bvh", "glb", "csv", "json")
BVH_EULER = "ZXY"  # channel order of every joint; R = Rz @ Rx @ Ry (intrinsic)
END_SITES_M = {
    "head": (0.0, 0.12, 0.0),
    "l_hand": (0.0, -0.08, 0.0),
    "r_hand": (0.0, -0.08, 0.0),
    "l_toes": (0.0, 0.0, 0.05),
    "r_toes": (0.0, 0.0, 0.05),
}


class ExportError(ValueError):
    """The result cannot be exported as asked (no such track, missing arrays)."""


def pick_track(result: dict, track: str | None = None) -> tuple[str, dict]:
    """(name, track dict): the named track, else physics when there is one, else kinematic."""
    tracks = result.get("tracks") or {}
    name = track or ("physics" if "physics" in tracks else "kinematic")
    if name not in tracks:
        raise ExportError(
            f"the result has no {name!r} track (it has: {', '.join(tracks) or 'none'}); "
            "pick another with --track, or run the physics stage first"
        )
    t = tracks[name]
    for key in ("root_pos_world", "root_quat_world", "joint_rotvecs", "joints_world"):
        if key not in t:
            raise ExportError(f"track {name!r} has no {key!r}; re-create the result with this version of physmotion")
    return name, t


def track_frames(track: dict) -> np.ndarray:
    """(T,) video frame index of each row of the track (physics tracks may start later)."""
    n = len(track["joints_world"])
    return np.asarray(track.get("frames", range(n)), dtype=int)


def piece_rows(result: dict, track: dict) -> list[np.ndarray]:
    """Row indices of the track in each piece of the video that it covers (one group without pieces)."""
    frames = track_frames(track)
    pieces = ((result.get("coverage") or {}).get("pieces")) or [{"first": int(frames[0]), "last": int(frames[-1])}]
    groups = [np.flatnonzero((frames >= p["first"]) & (frames <= p["last"])) for p in pieces]
    return [g for g in groups if len(g)]


def _one_piece(result: dict, track: dict, piece: int | None) -> np.ndarray:
    """Rows of one piece: `piece` (index into the pieces the track covers), by default the longest."""
    groups = piece_rows(result, track)
    if piece is None:
        return max(groups, key=len)
    if not 0 <= piece < len(groups):
        raise ExportError(f"piece {piece}: the track has {len(groups)} piece(s); give 0 to {len(groups) - 1}")
    return groups[piece]


# --- BVH -------------------------------------------------------------------------------------
def _links(result: dict) -> list[dict]:
    links = (result.get("body") or {}).get("links")
    if not links:
        raise ExportError("the result has no body.links (hierarchy and offsets); re-create it with this version")
    return links


def _children(links: list[dict]) -> dict:
    kids: dict = {l["name"]: [] for l in links}
    for l in links:
        if l["parent"] is not None:
            kids[l["parent"]].append(l["name"])
    return kids


def bvh_text(result: dict, track: str | None = None, scale: float = 100.0, piece: int | None = None) -> str:
    """BVH: hierarchy from the body's rest offsets (scaled, default centimetres), root with 6
    channels, every other joint 3 rotation channels in ZXY order, one motion line per frame (of one
    piece of a video in pieces: `piece`, by default the longest)."""
    _, t = pick_track(result, track)
    rows = _one_piece(result, t, piece)
    links = _links(result)
    kids = _children(links)
    by_name = {l["name"]: l for l in links}
    out = io.StringIO()
    out.write("HIERARCHY\n")

    def write(name: str, depth: int) -> None:
        pad = "  " * depth
        off = np.asarray(by_name[name]["offset"], dtype=float) * scale
        out.write(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name}\n{pad}{{\n")
        out.write(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}\n")
        chans = "6 Xposition Yposition Zposition " if depth == 0 else "3 "
        out.write(f"{pad}  CHANNELS {chans}Zrotation Xrotation Yrotation\n")
        for k in kids[name]:
            write(k, depth + 1)
        if not kids[name]:
            e = np.asarray(END_SITES_M.get(name, (0.0, 0.05, 0.0))) * scale
            out.write(f"{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}\n{pad}  }}\n")
        out.write(f"{pad}}}\n")

    write(links[0]["name"], 0)
    order = _dfs_order(links, kids)
    index = {l["name"]: i for i, l in enumerate(links)}
    root_pos = np.asarray(t["root_pos_world"], dtype=float)[rows] * scale
    root_R = Rotation.from_quat(np.asarray(t["root_quat_world"], dtype=float)[rows])
    rotvecs = np.asarray(t["joint_rotvecs"], dtype=float)[rows]  # (T, J, 3)
    T = len(root_pos)
    fps = float(result.get("fps") or 30.0)
    out.write(f"MOTION\nFrames: {T}\nFrame Time: {1.0 / fps:.8f}\n")
    eulers = {0: root_R.as_euler(BVH_EULER, degrees=True)}
    for name in order[1:]:
        i = index[name]
        eulers[i] = Rotation.from_rotvec(rotvecs[:, i - 1]).as_euler(BVH_EULER, degrees=True)
    for f in range(T):
        vals = list(root_pos[f])
        for name in order:
            vals += list(eulers[index[name]][f])
        out.write(" ".join(f"{v:.6f}" for v in vals) + "\n")
    return out.getvalue()


def _dfs_order(links: list[dict], kids: dict) -> list[str]:
    """Link names in the order their channels appear in the BVH motion lines."""
    order: list[str] = []

    def visit(n):
        order.append(n)
        for k in kids[n]:
            visit(k)

    visit(links[0]["name"])
    return order


# --- CSV / JSON ------------------------------------------------------------------------------
def joints_csv(result: dict, track: str | None = None, coords: str = "world") -> str:
    """One row per frame: frame, time_s, then <joint>_x, _y, _z for every result joint (metres)."""
    _, t = pick_track(result, track)
    key = f"joints_{coords}"
    if key not in t:
        raise ExportError(f"unknown coordinates {coords!r}; expected world or cam")
    P = np.asarray(t[key], dtype=float)
    frames = track_frames(t)
    fps = float(result.get("fps") or 30.0)
    names = result["joint_names"]
    out = io.StringIO()
    out.write(",".join(["frame", "time_s"] + [f"{n}_{a}" for n in names for a in "xyz"]) + "\n")
    for f, row in zip(frames, P):
        out.write(",".join([str(int(f)), f"{f / fps:.6f}"] + [f"{v:.6f}" for v in row.ravel()]) + "\n")
    return out.getvalue()


def joints_json(result: dict, track: str | None = None) -> dict:
    name, t = pick_track(result, track)
    return {
        "schema": "physmotion.joints/1",
        "track": name,
        "fps": result.get("fps"),
        "joint_names": result["joint_names"],
        "frames": track_frames(t).tolist(),
        "joints_world": t["joints_world"],
        "joints_cam": t.get("joints_cam"),
    }


# --- GLB -------------------------------------------------------------------------------------
def glb_bytes(result: dict, track: str | None = None) -> bytes:
    """glTF 2.0 binary: one node per body link (rest offsets as translations), animated by one
    clip per piece of the video ("motion", or "piece 1", "piece 2", ... for a video in pieces, each
    timed from the video's start): root translation and every link's rotation per frame (linear /
    slerp between frames)."""
    _, t = pick_track(result, track)
    links = _links(result)
    fps = float(result.get("fps") or 30.0)
    frames = track_frames(t)
    groups = piece_rows(result, t)
    root_pos = np.asarray(t["root_pos_world"], dtype="<f4")
    root_q = np.asarray(t["root_quat_world"], dtype=float)
    joint_q = Rotation.from_rotvec(np.asarray(t["joint_rotvecs"], dtype=float).reshape(-1, 3)).as_quat()
    joint_q = joint_q.reshape(len(frames), -1, 4)
    blobs: list[bytes] = []
    views, accessors = [], []

    def add(arr: np.ndarray, type_: str, minmax: bool = False) -> int:
        data = np.ascontiguousarray(arr, dtype="<f4").tobytes()
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data)})
        acc = {"bufferView": len(views) - 1, "componentType": 5126, "count": int(arr.shape[0]), "type": type_}
        if minmax:
            acc["min"], acc["max"] = [float(np.min(arr))], [float(np.max(arr))]
        accessors.append(acc)
        return len(accessors) - 1

    animations = []
    for k, rows in enumerate(groups):
        start = frames[groups[0][0]] if len(groups) == 1 else 0  # one clip starts at 0; pieces keep the video's times
        t_acc = add(((frames[rows] - start) / fps).astype("<f4"), "SCALAR", minmax=True)
        samplers, channels = [], []

        def animate(node: int, path: str, values: np.ndarray, type_: str) -> None:  # called in this iteration only
            samplers.append({"input": t_acc, "output": add(values, type_), "interpolation": "LINEAR"})  # noqa: B023
            channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})  # noqa: B023

        animate(0, "translation", root_pos[rows], "VEC3")
        animate(0, "rotation", _unit(root_q[rows]), "VEC4")
        for i in range(1, len(links)):
            animate(i, "rotation", _unit(joint_q[rows, i - 1]), "VEC4")
        animations.append(
            {"name": "motion" if len(groups) == 1 else f"piece {k + 1}", "samplers": samplers, "channels": channels}
        )
    kids = _children(links)
    index = {l["name"]: i for i, l in enumerate(links)}
    nodes = []
    for i, l in enumerate(links):
        node = {"name": l["name"], "translation": [float(v) for v in (root_pos[0] if i == 0 else l["offset"])]}
        if kids[l["name"]]:
            node["children"] = [index[k] for k in kids[l["name"]]]
        nodes.append(node)
    binary = b"".join(blobs)
    doc = {
        "asset": {"version": "2.0", "generator": "physmotion export"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "animations": animations,
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": views,
        "accessors": accessors,
    }
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<I4s", len(js), b"JSON")
        + js
        + struct.pack("<I4s", len(binary), b"BIN\0")
        + binary
    )


def _unit(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# --- one entry point -------------------------------------------------------------------------
MEDIA_TYPES = {"bvh": "text/plain", "glb": "model/gltf-binary", "csv": "text/csv", "json": "application/json"}


def export_bytes(result: dict, fmt: str, track: str | None = None, piece: int | None = None) -> bytes:
    """The export of `result` in format `fmt` (one of FORMATS) as bytes (`piece`: BVH only)."""
    if fmt == "bvh":
        return bvh_text(result, track, piece=piece).encode()
    if fmt == "glb":
        return glb_bytes(result, track)
    if fmt == "csv":
        return joints_csv(result, track).encode()
    if fmt == "json":
        return json.dumps(joints_json(result, track), separators=(",", ":")).encode()
    raise ExportError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")


def add_args(p):
    p.add_argument("result", help="a physmotion.result/1 JSON file")
    p.add_argument(
        "--format", choices=FORMATS, required=True, help="bvh (Blender/Maya/Unity), glb (glTF), csv or json of joints"
    )
    p.add_argument("-o", "--output", required=True, help="file to write")
    p.add_argument("--track", choices=["physics", "kinematic"], default=None, help="default: physics if present")
    p.add_argument(
        "--piece",
        type=int,
        default=None,
        metavar="K",
        help="BVH of a video in pieces (long gaps with no person): piece K (0-based; default the longest)",
    )


def main(args) -> int:
    from .schema import SchemaError, read_json

    try:
        result = read_json(args.result, "result")
        data = export_bytes(result, args.format, args.track, args.piece)
    except (SchemaError, ExportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(out)
    print(f"{args.format} written to {out} ({len(data)} bytes)")
    return 0
