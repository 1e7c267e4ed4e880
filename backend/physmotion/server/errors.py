"""JSON errors: every 4xx/5xx answers {"error": {"code", "message", "field"}}; messages say what is
wrong, the value, what was expected and what to do. Nothing internal (paths, tracebacks) leaks."""

from __future__ import annotations

import json

from flask import Flask, current_app, jsonify, request
from werkzeug.exceptions import HTTPException

from ..io import schema


class APIError(Exception):
    """Raised by a view: answered as JSON with this status."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None):
        super().__init__(message)
        self.status, self.code, self.message, self.field = status, code, message, field


def error_response(status: int, code: str, message: str, field: str | None = None):
    resp = jsonify({"error": {"code": code, "message": message, "field": field}})
    resp.status_code = status
    return resp


def not_found(what: str, value: str, listing: str = "/api/projects"):
    return APIError(
        404, "not_found", f"no {what} {str(value)[:80]!r}; list them with GET {listing} (ids are 32 hex digits)"
    )


def read_body(limit: int | None = None, what: str = "the JSON body", hint: str = "send a smaller document") -> bytes:
    """The request body, at most `limit` bytes (default JSON_MAX_BYTES): a larger Content-Length is a
    413 before anything is read, and a body without one is read only up to the limit."""
    limit = int(limit or current_app.config["JSON_MAX_BYTES"])
    n = request.content_length
    if n is not None and n > limit:
        raise too_large(what, n, limit, hint)
    data = request.stream.read(limit + 1)
    if len(data) > limit:
        raise too_large(what, None, limit, hint)
    return data


def too_large(what: str, size: int | None, limit: int, hint: str) -> APIError:
    have = f" ({size} bytes)" if size is not None else ""
    return APIError(413, "payload_too_large", f"{what}{have} is larger than the {mib(limit)} this route takes; {hint}")


def mib(n: int) -> str:
    return f"{n / 2**20:g} MiB" if n >= 2**20 else f"{n} bytes"


def parse_json(data: bytes, what: str = "the body"):
    """JSON text -> value; 400 for malformed JSON, NaN/Infinity and nesting deeper than JSON_MAX_DEPTH."""
    max_depth = int(current_app.config["JSON_MAX_DEPTH"])
    try:
        doc = json.loads(data, parse_constant=_reject_constant)
    except RecursionError:
        doc = None
    except ValueError as e:
        raise APIError(400, "malformed_json", f"{what} is not valid JSON ({_short(e)}); send a JSON object") from None
    if doc is None or not depth_within(doc, max_depth):
        raise APIError(
            400,
            "too_deep",
            f"{what} nests arrays or objects more than {max_depth} deep; "
            "no document of this API needs that many levels",
        )
    return doc


def _short(e: ValueError) -> str:
    return str(e)[:200]


def depth_within(doc, max_depth: int) -> bool:
    """Whether no array or object in `doc` sits more than max_depth levels deep (iterative: no recursion)."""
    stack = [(doc, 1)] if isinstance(doc, (dict, list)) else []
    while stack:
        x, d = stack.pop()
        for v in x.values() if isinstance(x, dict) else x:
            if isinstance(v, (dict, list)):
                if d >= max_depth:
                    return False
                stack.append((v, d + 1))
    return True


def json_body(required: bool = True, limit: int | None = None, hint: str = "send a smaller document") -> dict:
    """The request's JSON object, read with a size limit and parsed with a depth limit; 413/415/400
    with a clear message when it is not one."""
    if request.content_length:
        _require_json()
    data = read_body(limit, "the JSON body", hint)
    if not data:
        if required:
            raise APIError(
                400, "missing_body", "the request has no body; send a JSON object with Content-Type: application/json"
            )
        return {}
    _require_json()
    doc = parse_json(data)
    if not isinstance(doc, dict):
        raise APIError(400, "malformed_json", f"the body is a JSON {type(doc).__name__}; expected a JSON object")
    try:
        schema.check_finite(doc)
    except schema.SchemaError as e:
        raise APIError(422, "invalid", str(e), e.field) from None
    return doc


def _require_json() -> None:
    if not (request.mimetype or "").endswith("json"):
        raise APIError(
            415,
            "unsupported_media_type",
            f"Content-Type is {request.mimetype or 'missing'!r}; send JSON with Content-Type: application/json",
        )


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows; use a finite number")


def _http_code(e: HTTPException) -> str:
    return (e.name or "error").lower().replace(" ", "_").replace("'", "")


def _require_length():
    """A chunked request body would reach the app empty (the WSGI bridge gives no length): say so."""
    if "chunked" in request.headers.get("Transfer-Encoding", "").lower() and request.content_length is None:
        return error_response(
            411,
            "length_required",
            "the body was sent in chunks without Content-Length; send it "
            "with a Content-Length header (as browsers and HTTP libraries do for a file or JSON)",
        )
    return None


def init_app(app: Flask) -> None:
    app.before_request(_require_length)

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
            return error_response(
                413,
                "payload_too_large",
                f"the request body is larger than the limit of {limit} bytes "
                f"({limit / 2**20:.0f} MiB); send a shorter video or raise MAX_CONTENT_LENGTH",
            )
        if e.code == 404:
            return error_response(
                404, "not_found", f"no route {request.path!r}; the API is described at /api/openapi.json"
            )
        if e.code == 405:
            return error_response(
                405,
                "method_not_allowed",
                f"{request.method} is not allowed on {request.path}; allowed: "
                f"{', '.join(getattr(e, 'valid_methods', None) or [])}",
            )
        return error_response(e.code or 500, _http_code(e), e.description or e.name)

    @app.errorhandler(Exception)
    def _internal(e: Exception):
        app.logger.exception("unhandled error on %s %s", request.method, request.path)
        return error_response(
            500,
            "internal",
            f"the server failed on {request.method} {request.path} ({type(e).__name__}); see the server log",
        )
