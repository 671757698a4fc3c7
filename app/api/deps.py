"""Dependencies shared by the routers: the services (built in the app's lifespan), and authentication by role."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request, WebSocket

from app.errors import Forbidden, Unauthorized
from app.services import Services
from app.store.models import ApiKey, Role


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


def require(role: Role):  # noqa: ANN201 - returns a dependency
    """A dependency that admits callers with `role` (or operator)."""

    def check(request: Request, services: ServicesDep) -> ApiKey | None:
        return authenticate(services, request.headers.get("authorization"), request.query_params.get("token"), role)

    return Depends(check)


def authenticate_ws(websocket: WebSocket, role: Role) -> ApiKey | None:
    """Authentication for WebSockets (header or `?token=`)."""
    services: Services = websocket.app.state.services
    return authenticate(services, websocket.headers.get("authorization"), websocket.query_params.get("token"), role)


OperatorDep = require("operator")
StationDep = require("station")
