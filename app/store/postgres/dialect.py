"""PostgreSQL's SQL for the shared job queue and key store: `%s` placeholders, row locks, `= ANY(array)`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import psycopg
from psycopg.rows import dict_row

from app.store.dialect import Connection, Dialect


class PgDialect(Dialect):
    """Rows read with `FOR UPDATE` stay locked until the transaction ends; a claim skips locked ones."""

    mark = "%s"
    for_update = " FOR UPDATE"
    skip_locked = " FOR UPDATE SKIP LOCKED"
    order_key = "seq"

    def any_of(self, column: str, values: Sequence[Any]) -> tuple[str, list[Any]]:
        """`column = ANY(?)` with the values as one array parameter."""
        return f"{column} = ANY(?)", [list(values)]

    def named_rows(self, conn: Connection) -> Connection:
        """A cursor that returns rows as dicts."""
        return cast(Connection, cast(psycopg.Connection[Any], conn).cursor(row_factory=dict_row))


POSTGRES = PgDialect()
