"""Where scenario files live and the names they go by, in a module that imports nothing heavy:
the command line checks a scenario's name with it before it imports the library (numba, scipy:
seconds), and :func:`tunebench.model.scenario.load_scenario` reads the file it names.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path


def shipped_scenario_dirs() -> list[Path]:
    """Where shipped scenarios live: the package's ``scenarios`` resource (in a source checkout a
    link to the repository's ``scenarios/``; in a wheel, the files themselves)."""
    folder = Path(str(importlib.resources.files("tunebench") / "scenarios"))
    return [folder] if folder.is_dir() else []


def _scenario_files() -> dict[str, list[Path]]:
    """Scenario name (file stem) -> its files, ./scenarios/ of the working directory first;
    a folder that is both (the source checkout) counts once."""
    found: dict[str, list[Path]] = {}
    folders: list[Path] = []
    for folder in [Path.cwd() / "scenarios", *shipped_scenario_dirs()]:
        if folder.is_dir() and folder.resolve() not in {f.resolve() for f in folders}:
            folders.append(folder)
    for folder in folders:
        for path in sorted(folder.glob("*.toml")):
            found.setdefault(path.stem, []).append(path)
    return found


def available_scenarios() -> dict[str, Path]:
    """Scenario name (file stem) -> file; ./scenarios/ of the working directory wins."""
    return {name: paths[0] for name, paths in _scenario_files().items()}


def shadowed_scenarios() -> dict[str, Path]:
    """Name -> the shipped file that a different ./scenarios/<name>.toml hides."""
    hidden = {}
    for name, paths in _scenario_files().items():
        if len(paths) > 1 and _read_bytes(paths[0]) != _read_bytes(paths[1]):
            hidden[name] = paths[1]
    return hidden


def _read_bytes(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None
