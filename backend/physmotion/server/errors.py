"""JSON errors: every 4xx/5xx answers {"error": {"code", "message", "field"}}; messages say what is
wrong, the value, what was expected and what to do. Nothing internal (paths, tracebacks) leaks."""
from __future__ import annotations

import json

from flask import Flask, current_app, jsonify, request
from werkzeug.exceptions import HTTPException

from .. import schema


class APIError(Exception):
    """Raised by a view: answered as JSON with this status."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None):
        super().__init__(message)
        self.status, self.code, self.message, self.field = status, code, message, field


def error_response(status: int, code: str, message: str, field: str | None = None):
    resp = jsonify({"error": {"code": code, "message": message, "field": field}})
    resp.status_code = status
    return resp


def not_found(what: str, value: str):
    return APIError(404, "not_found", f"no {what} {value!r}; list them with GET /api/projects (ids are 32 hex digits)")


def json_body(required: bool = True) -> dict:
    """The request's JSON object; 415/400 with a clear message when it is not one."""
    data = request.get_data(cache=True)
    if not data:
        if required:
            raise APIError(400, "missing_body", "the request has no body; send a JSON object with Content-Type: application/json")
        return {}
    if not (request.mimetype or "").endswith("json"):
        raise APIError(415, "unsupported_media_type",
                       f"Content-Type is {request.mimetype or 'missing'!r}; send JSON with Content-Type: application/json")
    try:
        doc = json.loads(data, parse_constant=_reject_constant)
    except ValueError as e:
        raise APIError(400, "malformed_json", f"the body is not valid JSON ({e}); send a JSON object") from None
    if not isinstance(doc, dict):
        raise APIError(400, "malformed_json", f"the body is a JSON {type(doc).__name__}; expected a JSON object")
    try:
        schema.check_finite(doc)
    except schema.SchemaError as e:
        raise APIError(422, "invalid", str(e), e.field) from None
    return doc


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows; use a finite number")


def _http_code(e: HTTPException) -> str:
    return (e.name or "error").lower().replace(" ", "_").replace("'", "")


def init_app(app: Flask) -> None:
    @app.errorhandler(APIError)
    def _api(e: APIError):
        return error_response(e.status, e.code, e.message, e.field)

    @app.errorhandler(schema.SchemaError)
    def _schema(e: schema.SchemaError):
        return error_response(422, "invalid", str(e), e.field)

    @app.errorhandler(HTTPException)
    def _http(e: HTTPException):
        if e.code == 413:
            limit = current_app.config["MAX_CONTENT_LENGTH"]
            return error_response(413, "payload_too_large", f"the request body is larger than the limit of {limit} bytes "
                                  f"({limit / 2**20:.0f} MiB); send a shorter video or raise MAX_CONTENT_LENGTH")
        if e.code == 404:
            return error_response(404, "not_found", f"no route {request.path!r}; the API is described at /api/openapi.json")
        if e.code == 405:
            return error_response(405, "method_not_allowed", f"{request.method} is not allowed on {request.path}; "
                                  f"allowed: {', '.join(e.valid_methods or [])}")
        return error_response(e.code or 500, _http_code(e), e.description or e.name)

    @app.errorhandler(Exception)
    def _internal(e: Exception):
        app.logger.exception("unhandled error on %s %s", request.method, request.path)
        return error_response(500, "internal", f"the server failed on {request.method} {request.path} "
                              f"({type(e).__name__}); see the server log")
