"""A throwaway PostgreSQL server on a unix socket, for the tests and the worker benchmark.

    with throwaway_postgres() as url:   # postgresql+psycopg://postgres@/postgres?host=...
        ...

Debian's PostgreSQL 15 server binaries (``apt-get install postgresql``) live in
/usr/lib/postgresql/<version>/bin. The server refuses to run as root, so when we are root it
runs as the ``postgres`` user, in a temporary folder that user owns; it listens on no TCP
port, only on a socket in that folder, and trusts local connections.
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import subprocess
import tempfile
from collections.abc import Iterator

__all__ = ["find_pg_bin", "throwaway_postgres"]


def find_pg_bin() -> str | None:
    """The folder holding initdb and pg_ctl, or None."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), reverse=True)
    if found:
        return os.path.dirname(found[0])
    on_path = shutil.which("initdb")  # resolve a symlink: the other tools sit beside the real one
    return os.path.dirname(os.path.realpath(on_path)) if on_path else None


@contextlib.contextmanager
def throwaway_postgres(database: str = "tunebench") -> Iterator[str]:
    """Start a server, create ``database``, yield its SQLAlchemy URL, stop and delete it all."""
    bin_dir = find_pg_bin()
    if bin_dir is None:
        raise FileNotFoundError("no PostgreSQL server binaries (initdb, pg_ctl)")
    root = tempfile.mkdtemp(prefix="tbpg-", dir="/tmp")  # short: a socket path is <= 107 bytes
    as_user: list[str] = []
    if os.geteuid() == 0:
        user = pwd.getpwnam("postgres")
        os.chown(root, user.pw_uid, user.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    data = os.path.join(root, "data")

    def run(*cmd: str) -> None:
        subprocess.run([*as_user, *cmd], check=True, capture_output=True, timeout=120)

    try:
        run(f"{bin_dir}/initdb", "-D", data, "-U", "postgres", "--auth=trust", "-E", "UTF8")
        options = f"-k {root} -c listen_addresses='' -c fsync=off -c max_connections=50"
        run(f"{bin_dir}/pg_ctl", "-D", data, "-o", options, "-l", f"{root}/log", "-w", "start")
        try:
            run(f"{bin_dir}/createdb", "-h", root, "-U", "postgres", database)
            yield f"postgresql+psycopg://postgres@/{database}?host={root}"
        finally:
            run(f"{bin_dir}/pg_ctl", "-D", data, "-m", "immediate", "-w", "stop")
    finally:
        shutil.rmtree(root, ignore_errors=True)
