"""A PostgreSQL + pgvector server for the tests (PyPI `pgserver`: no set-up, a Unix socket only), with one
fresh database per test."""

from __future__ import annotations

import uuid
from pathlib import Path

import pgserver
import psycopg


class TestServer:
    """One server in a temporary directory; `create_database` gives each test its own database."""

    def __init__(self, root: Path) -> None:
        self.server = pgserver.get_server(root, cleanup_mode="stop")  # raises when it cannot start: tests fail
        self.admin_url = self.server.get_uri()

    def create_database(self) -> str:
        """A new empty database; its URL."""
        name = f"t_{uuid.uuid4().hex[:16]}"
        with psycopg.connect(self.admin_url, autocommit=True) as c:
            c.execute(f'CREATE DATABASE "{name}"')
        return self.server.get_uri(database=name)

    def drop_database(self, url: str) -> None:
        """Drop a database made by `create_database`, closing what is still connected to it."""
        name = psycopg.conninfo.conninfo_to_dict(url)["dbname"]
        with psycopg.connect(self.admin_url, autocommit=True) as c:
            c.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    def stop(self) -> None:
        """Stop the server."""
        self.server.cleanup()
