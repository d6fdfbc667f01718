"""The Optuna storages the scale-out and fault tests run on: a journal file, and a real PostgreSQL server.

The server is the one ``SB3_GRCPO_TEST_POSTGRES_URL`` names (``bash .ci/run`` installs Debian's postgresql,
starts it on 127.0.0.1 and sets the variable). Each test gets a schema of its own (dropped afterwards) through
the URL's ``options=-csearch_path=...``, so tests on parallel pytest workers never share a study. Without a
reachable server the tests skip with a one-line reason, except in CI (``CI=true``), where they fail.
"""

from __future__ import annotations

import os
import re
import uuid
from collections.abc import Iterator
from urllib.parse import quote

import pytest

URL_VARIABLE = "SB3_GRCPO_TEST_POSTGRES_URL"


def _connect(url: str):
    import psycopg

    return psycopg.connect(url.replace("postgresql+psycopg://", "postgresql://", 1), connect_timeout=5, autocommit=True)


def server_url() -> str:
    """The test server's URL; skips (fails in CI) when it is not set or not reachable."""
    url = os.environ.get(URL_VARIABLE)
    reason = None
    if not url:
        reason = f"{URL_VARIABLE} is not set (bash .ci/run starts a PostgreSQL server and sets it)"
    else:
        try:
            _connect(url).close()
        except Exception as error:  # the driver missing, no server, a refused login: all one reason
            shown = re.sub(r"://([^:/@]+):[^@]*@", r"://\1:***@", url)  # no password in the log
            reason = f"no PostgreSQL server at {shown}: {type(error).__name__}: {str(error).splitlines()[0]}"
    if reason is not None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI must run the PostgreSQL tests: {reason}")
        pytest.skip(reason)
    return url


def with_search_path(url: str, schema: str) -> str:
    """``url`` whose connections work in ``schema`` (libpq's ``options``, passed on by SQLAlchemy)."""
    return f"{url}{'&' if '?' in url else '?'}options={quote(f'-csearch_path={schema}')}"


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A PostgreSQL storage URL with a fresh, empty schema."""
    url = server_url()
    schema = f"test_{uuid.uuid4().hex[:12]}"
    with _connect(url) as connection:
        connection.execute(f"CREATE SCHEMA {schema}")
    try:
        yield with_search_path(url, schema)
    finally:
        with _connect(url) as connection:
            connection.execute(f"DROP SCHEMA {schema} CASCADE")


@pytest.fixture(params=["journal", "postgres"])
def storage_kind(request) -> str:
    """Both kinds of storage: ``journal`` or ``postgres`` (the latter needs :func:`server_url`)."""
    if request.param == "postgres":
        server_url()
    return request.param
