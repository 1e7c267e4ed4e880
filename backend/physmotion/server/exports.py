"""Export a project's motion: BVH, GLB, CSV or JSON of joint positions (physmotion.io.export)."""

from __future__ import annotations

from flask import Blueprint, Response, request

from ..io import export
from .data import load_result
from .errors import APIError

bp = Blueprint("exports", __name__, url_prefix="/api/projects/<pid>")


@bp.get("/export")
def export_motion(pid: str):
    """?format=bvh|glb|csv|json&track=physics|kinematic (default: physics when there is one)."""
    fmt = request.args.get("format", "bvh")
    track = request.args.get("track")
    if fmt not in export.FORMATS:
        raise APIError(400, "invalid", f"format {fmt!r}: expected one of {', '.join(export.FORMATS)}", "format")
    if track not in (None, "physics", "kinematic"):
        raise APIError(400, "invalid", f"track {track!r}: expected physics or kinematic", "track")
    result = load_result(pid)["doc"]
    try:
        data = export.export_bytes(result, fmt, track)
    except export.ExportError as e:
        raise APIError(404, "no_result", str(e), "track") from None
    return Response(
        data, mimetype=export.MEDIA_TYPES[fmt], headers={"Content-Disposition": f'attachment; filename="motion.{fmt}"'}
    )
