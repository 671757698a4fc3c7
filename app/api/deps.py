"""Dependencies shared by the routers: the services (built in the app's lifespan), and authentication by role.

Keys come in the `Authorization: Bearer <key>` header. `?token=<key>` is accepted only where a client
cannot send headers: WebSockets (browsers) and map tiles (an `<img>`); elsewhere it is refused, so keys
do not end up in URLs that get logged, bookmarked or shared.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request, Security, WebSocket
from fastapi.security import APIKeyQuery, HTTPAuthorizationCredentials, HTTPBearer

from app.errors import Forbidden, Unauthorized
from app.services import Services
from app.store.models import ApiKey, Role

# declared for the OpenAPI document (the checks below read the request themselves, for their own messages)
BEARER = HTTPBearer(auto_error=False, description="an API key: `Authorization: Bearer vnps_...`")
TOKEN = APIKeyQuery(name="token", auto_error=False, description="the API key, where no header can be sent")


def get_services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


def authenticate(services: Services, authorization: str | None, token: str | None, role: Role) -> ApiKey | None:
    """The caller's key if it may act as `role` (operators may do everything); None when auth is off."""
    if not services.settings.auth:
        return None
    secret = token
    if authorization:
        scheme, _, value = authorization.partition(" ")
        if scheme.lower() != "bearer" or not value:
            raise Unauthorized("the Authorization header must be 'Bearer <key>'")
        secret = value.strip()
    if not secret:
        raise Unauthorized("an API key is required (Authorization: Bearer <key>)")
    key = services.stores.keys.verify_key(secret)
    if key is None:
        raise Unauthorized("unknown or revoked API key")
    if role == "operator" and key.role != "operator":
        raise Forbidden(f"a {key.role} key may not do this; an operator key is needed")
    return key


def _header_only(request: Request, role: Role) -> ApiKey | None:
    services: Services = request.app.state.services
    if request.query_params.get("token") is not None and services.settings.auth:
        raise Unauthorized("`?token=` is accepted only for WebSockets and tiles; send Authorization: Bearer <key>")
    return authenticate(services, request.headers.get("authorization"), None, role)


def require(role: Role):  # noqa: ANN201 - returns a dependency
    """A dependency that admits callers with `role` (or operator), by the Authorization header."""

    def check(request: Request, _: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)]) -> ApiKey | None:
        return _header_only(request, role)

    return Depends(check)


def require_tile_key(
    request: Request, services: ServicesDep,
    _: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)],
    __: Annotated[str | None, Security(TOKEN)],
) -> ApiKey | None:
    """A station (or operator) key by header, or as `?token=` (an `<img>` cannot send headers)."""
    return authenticate(services, request.headers.get("authorization"), request.query_params.get("token"), "station")


def authenticate_ws(websocket: WebSocket, role: Role) -> ApiKey | None:
    """Authentication for WebSockets (header or `?token=`)."""
    services: Services = websocket.app.state.services
    return authenticate(services, websocket.headers.get("authorization"), websocket.query_params.get("token"), role)


OperatorDep = require("operator")
StationDep = require("station")
TileKeyDep = Depends(require_tile_key)
