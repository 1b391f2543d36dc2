"""The package version, in a module of its own so that any layer can record it; and the commit
of the source it runs from, when that is a git checkout."""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["__version__", "source_commit"]

__version__ = "0.1.0"


def source_commit(folder: Path = Path(__file__).parent) -> str:
    """The git commit ``folder`` (default the package's source) is at, with ``(modified)``
    when tracked files under it have uncommitted changes; "" outside a git checkout (an
    installed wheel) or without git."""

    def git(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["git", "-C", str(folder), *args],
            capture_output=True,
            text=True,
            check=False,
            timeout=10,
        )

    try:
        head = git("rev-parse", "HEAD")
        if head.returncode != 0:
            return ""
        changed = git("status", "--porcelain", "--untracked-files=no", "--", ".")
    except (OSError, subprocess.SubprocessError):
        return ""
    modified = " (modified)" if changed.returncode == 0 and changed.stdout.strip() else ""
    return head.stdout.strip() + modified
