"""Who may use the service, checked before every request:

- **Host**: the Host header must be a name of this server: a loopback name or address, an address
  of the bind (any address on a wildcard bind), the machine's own names, or one of ALLOWED_HOSTS
  (`PHYSMOTION_HOSTS`). A web page that re-points its own domain at this machine (DNS rebinding)
  sends its own name and is refused (400).
- **Origin**, when the browser sends one, must be this server's own (its host and port as in the
  Host header) or one of CORS_ORIGINS (403).
- **State-changing requests** (POST, PUT, PATCH, DELETE) must be JSON or carry an
  `X-Requested-With` or `Authorization` header: a browser sends neither cross-site without a CORS
  preflight, which this server does not grant, so no other page can post a form or a text/plain
  body here (403).
- **Token**: TOKEN (`PHYSMOTION_TOKEN`). On a loopback bind it is optional; on any other bind it is
  required, and generated (and printed with the studio's address) when none is given. With a token
  every request but GET /api/health needs `Authorization: Bearer <token>` or the studio's cookie,
  which opening the printed link (`/?token=<token>`) sets (401 otherwise).
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import socket
from urllib.parse import urlencode, urlsplit

from flask import Flask, Response, current_app, jsonify, redirect, request
from werkzeug.wrappers import Response as WerkzeugResponse

COOKIE = "physmotion_token"
HEADER = "X-Requested-With"
OPEN_PATHS = ("/api/health",)
CHANGES = ("POST", "PUT", "PATCH", "DELETE")
WILDCARDS = ("", "0.0.0.0", "::", "*")


# --- the bind ------------------------------------------------------------------------------------
def bind_host(bind: str | None) -> str:
    """The host part of "host:port" ("[::1]:8000" -> "::1"); loopback when not known."""
    if not bind:
        return "127.0.0.1"
    if bind.startswith("unix:") or bind.startswith("fd://"):
        return "127.0.0.1"  # a socket only a local proxy reaches
    bind = bind.split(",")[0].strip()
    if bind.startswith("["):
        return bind[1 : bind.index("]")]
    return bind.rsplit(":", 1)[0] if bind.count(":") == 1 else bind


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve_token(bind: str | None, token: str | None) -> tuple[str | None, bool]:
    """(token in force, whether it was generated): a non-loopback bind always gets one."""
    if token:
        return token, False
    if is_loopback(bind_host(bind)):
        return None, False
    return secrets.token_urlsafe(24), True


def studio_links(bind: str | None, token: str | None) -> list[str]:
    """The addresses to open, with the token that sets the studio's cookie."""
    host = bind_host(bind)
    port = (bind or "127.0.0.1:8000").split(",")[0].rsplit(":", 1)[-1]
    hosts = ["127.0.0.1", socket.gethostname()] if host in WILDCARDS else [f"[{host}]" if ":" in host else host]
    query = f"?{urlencode({'token': token})}" if token else ""
    return [f"http://{h}:{port}/{query}" for h in hosts]


# --- the checks ----------------------------------------------------------------------------------
def host_name(raw: str) -> str:
    """The name of a Host header without its port, lower case ("[::1]:8000" -> "::1")."""
    raw = raw.strip().lower()
    if raw.startswith("["):
        return raw[1 : raw.find("]")] if "]" in raw else raw
    return raw.rsplit(":", 1)[0].rstrip(".") if raw.count(":") == 1 else raw.rstrip(".")


def host_allowed(name: str, bind: str, extra: frozenset) -> bool:
    if "*" in extra or name in extra or any(e.startswith(".") and name.endswith(e) for e in extra):
        return True
    if name == "localhost" or name.endswith(".localhost") or name in own_names():
        return True
    try:
        ip = ipaddress.ip_address(name)
    except ValueError:
        return False
    return ip.is_loopback or bind in WILDCARDS or name == bind


def own_names() -> frozenset:
    names = {socket.gethostname().lower()}
    try:
        names.add(socket.getfqdn().lower())
    except OSError:
        pass
    return frozenset(n for n in names if n)


def origin_allowed(origin: str, host_header: str, cors: frozenset) -> bool:
    if origin in cors:
        return True
    netloc = urlsplit(origin).netloc.lower()
    return bool(netloc) and netloc == host_header.strip().lower()


def token_given(token: str) -> bool:
    auth = request.headers.get("Authorization", "")
    offered = auth[7:].strip() if auth[:7].lower() == "bearer " else request.cookies.get(COOKIE, "")
    return bool(offered) and hmac.compare_digest(offered.encode(), token.encode())


# --- answers ---------------------------------------------------------------------------------------
def _error(status: int, code: str, message: str, field: str | None = None) -> Response:
    resp = jsonify({"error": {"code": code, "message": message, "field": field}})
    resp.status_code = status
    return resp


def _unauthorized() -> Response:
    msg = (
        "this server needs its access token: send the header Authorization: Bearer <token> (PHYSMOTION_TOKEN, or "
        "the token the server printed when it started), or open the link it printed (…/?token=<token>) in the browser"
    )
    if request.path.startswith("/api/"):
        resp = _error(401, "unauthorized", msg)
    else:
        resp = Response(
            f"<!doctype html><title>physmotion: token needed</title><p>{msg}</p>", 401, mimetype="text/html"
        )
    resp.headers["WWW-Authenticate"] = 'Bearer realm="physmotion"'
    return resp


def _cookie_from_link(token: str) -> WerkzeugResponse | None:
    """GET /<studio path>?token=T: set the studio's cookie and answer the same address without the token."""
    given = request.args.get("token")
    if given is None or request.method != "GET" or request.path.startswith("/api/"):
        return None
    if not hmac.compare_digest(given.encode(), token.encode()):
        return _unauthorized()
    rest = [(k, v) for k, v in request.args.items(multi=True) if k != "token"]
    resp = redirect(request.path + (f"?{urlencode(rest)}" if rest else ""), 303)
    resp.set_cookie(COOKIE, token, httponly=True, samesite="Lax", path="/", secure=request.is_secure)
    return resp


def check() -> WerkzeugResponse | None:
    """The before_request hook: None lets the request through."""
    cfg = current_app.extensions["physmotion.guard"]
    raw_host = request.headers.get("Host", "")
    name = host_name(raw_host)
    if not host_allowed(name, cfg["bind"], cfg["hosts"]):
        return _error(
            400,
            "bad_host",
            f"Host {raw_host[:80]!r} is not a name of this server; open it by an address "
            f"it answers to (e.g. http://127.0.0.1), or add the name to PHYSMOTION_HOSTS",
            "Host",
        )
    origin = request.headers.get("Origin")
    if origin is not None and not origin_allowed(origin, raw_host, cfg["cors"]):
        return _error(
            403,
            "forbidden_origin",
            f"requests from pages of {origin[:80]!r} are not accepted; use the studio "
            "this server serves, or add the origin to CORS_ORIGINS (--cors)",
            "Origin",
        )
    if cfg["token"] and request.path not in OPEN_PATHS and request.method != "OPTIONS":  # preflights carry no token
        link = _cookie_from_link(cfg["token"])
        if link is not None:
            return link
        if not token_given(cfg["token"]):
            return _unauthorized()
    return _check_change()


def _check_change() -> Response | None:
    """State-changing requests only as JSON or with a header no cross-site form can send."""
    if request.method not in CHANGES or request.routing_exception is not None:
        return None
    if (request.mimetype or "").endswith("json") or request.headers.get(HEADER) or request.headers.get("Authorization"):
        return None
    return _error(
        403,
        "header_required",
        f"{request.method} {request.path} needs Content-Type: application/json or an "
        f"{HEADER} header (so that no other web page can send it from a browser); the studio and physmotion's "
        f"scripts send it, with curl add -H '{HEADER}: physmotion'",
        HEADER,
    )


def init_app(app: Flask) -> None:
    bind = app.config.get("BIND") or os.environ.get("PHYSMOTION_BIND")
    token, generated = resolve_token(bind, app.config.get("TOKEN") or os.environ.get("PHYSMOTION_TOKEN"))
    extra = [h for h in os.environ.get("PHYSMOTION_HOSTS", "").split(",") if h.strip()]
    hosts = frozenset(h.strip().lower() for h in list(app.config.get("ALLOWED_HOSTS") or ()) + extra)
    app.extensions["physmotion.guard"] = {
        "bind": bind_host(bind),
        "token": token,
        "hosts": hosts,
        "cors": frozenset(app.config.get("CORS_ORIGINS") or ()),
    }
    app.config["TOKEN"] = token
    if generated:
        print(
            "physmotion: no PHYSMOTION_TOKEN was given for a bind on "
            f"{bind}; this run's token is {token}\n" + "".join(f"  open {u}\n" for u in studio_links(bind, token)),
            flush=True,
        )
    app.before_request(check)
