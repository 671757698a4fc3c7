"""The few ways the two backends' SQL differs for the job queue and the key store, and the small connection
surface those stores use; each database carries its dialect (`db.dialect`)."""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import Any, Protocol


class Cursor(Protocol):
    """What a statement gives back: its rows and how many it changed."""

    @property
    def rowcount(self) -> int:
        """Rows the statement changed."""
        ...

    def fetchone(self) -> Any:
        """The next row, or None."""
        ...

    def fetchall(self) -> list[Any]:
        """The remaining rows."""
        ...


class Connection(Protocol):
    """A connection (or cursor) that runs a statement with its parameters."""

    def execute(self, query: str, params: Sequence[Any] = ..., /) -> Cursor:
        """Run one statement."""
        ...


class Dialect:
    """SQLite's: `?` placeholders, no row locks (a write transaction holds the whole file), `IN (...)` lists
    and rows that read by column name already. Statements are written with `?` and passed through `sql`."""

    mark = "?"
    for_update = ""  # locks the rows a transaction reads
    skip_locked = ""  # the same, skipping rows another transaction holds
    order_key = "rowid"  # orders rows inserted within one second

    def sql(self, query: str) -> str:
        """The statement, written with `?` placeholders, with this dialect's."""
        return query if self.mark == "?" else query.replace("?", self.mark)

    def run(self, c: Connection, query: str, params: Sequence[Any] = ()) -> Cursor:
        """Run one statement written with `?` placeholders on `c`."""
        return c.execute(self.sql(query), params)

    def any_of(self, column: str, values: Sequence[Any]) -> tuple[str, list[Any]]:
        """A condition that `column` is one of `values` (written with `?`), and its parameters."""
        return f"{column} IN ({', '.join('?' * len(values))})", list(values)

    def named_rows(self, conn: Connection) -> Connection:
        """Something to run statements on whose rows read by column name."""
        return conn


SQLITE = Dialect()


class SqlDatabase(Protocol):
    """A database the shared stores run on: its dialect and its transactions."""

    dialect: Dialect

    def tx(self) -> AbstractContextManager[Connection]:
        """A read-write transaction."""
        ...

    def read(self) -> AbstractContextManager[Connection]:
        """A connection for reads."""
        ...
