"""Gains files: the TOML that ``tune`` writes and ``bench --gains`` / ``check`` read.

controller = "abca"
[gains]                  # any subset of the controller's gain names; the rest keep defaults
k1 = 812.0
gamma = [90.0, 10.0, 1.0, 1e-25]
[provenance]             # free-form: version, study, trial, objective, scenarios, seed, date
study = "abca-rms-mean-..."
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import tomli_w

from tunebench.controllers import get_controller
from tunebench.display import text
from tunebench.errors import TunebenchError
from tunebench.model.plant import PlantParams

__all__ = ["GainSet", "GainsFileError", "read_gains_file", "write_atomic", "write_gains_file"]


class GainsFileError(TunebenchError):
    """A gains file that cannot be used; the message names the file and the key."""


@dataclasses.dataclass(frozen=True)
class GainSet:
    controller: str
    gains: dict[str, Any]
    label: str
    provenance: dict[str, Any] = dataclasses.field(default_factory=dict)
    path: str = ""


def read_gains_file(path: str | Path, controller: str | None = None) -> GainSet:
    """Read and validate a gains file; ``controller`` (if given) must match the file's."""
    path = Path(path)
    source = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GainsFileError(f"{source}: no such gains file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise GainsFileError(f"{source}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise GainsFileError(f"{source}: TOML syntax error: {exc}") from None
    for key in data:
        if key not in ("controller", "gains", "provenance"):
            raise GainsFileError(
                f"{source}: unknown key '{key}' (allowed: controller, gains, provenance)"
            )
    name = data.get("controller")
    if not isinstance(name, str):
        raise GainsFileError(f"{source}: key 'controller' must be a controller name")
    try:
        ctrl = get_controller(name)
    except TunebenchError as exc:
        raise GainsFileError(f"{source}: key 'controller': {exc}") from None
    if controller is not None and get_controller(controller).name != ctrl.name:
        raise GainsFileError(
            f"{source}: key 'controller' is {ctrl.name!r}, but {controller!r} was asked for"
        )
    gains = data.get("gains", {})
    provenance = data.get("provenance", {})
    if not isinstance(gains, dict):
        raise GainsFileError(f"{source}: key 'gains' must be a table")
    if not isinstance(provenance, dict):
        raise GainsFileError(f"{source}: key 'provenance' must be a table")
    try:
        ctrl.check_alone(gains)
    except TunebenchError as exc:
        raise GainsFileError(f"{source}: key 'gains': {exc}") from None
    # The label reaches tables, figures and JSON: printable text even for a non-UTF-8 name.
    return GainSet(ctrl.name, dict(gains), text(path.stem), dict(provenance), source)


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write to a temporary file beside ``path`` and rename it over: never half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_gains_file(
    path: str | Path,
    controller: str,
    gains: Mapping[str, Any],
    provenance: Mapping[str, Any] | None = None,
    models: Sequence[PlantParams] = (PlantParams(),),
) -> None:
    """Write a gains file atomically; the gains are validated first, against each of the
    controllers' ``models`` they were made for (a default may follow the model: ABCA's theta0
    is the model's [B, A_f, 0, C_t], which the tuned bounds around it must hold)."""
    ctrl = get_controller(controller)
    for model in models:
        ctrl.resolve(gains, model)
    plain = {k: list(v) if isinstance(v, (tuple, list)) else float(v) for k, v in gains.items()}
    doc = {"controller": ctrl.name, "gains": plain, "provenance": dict(provenance or {})}
    write_atomic(path, tomli_w.dumps(doc).encode())
