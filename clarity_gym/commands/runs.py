"""What identifies a command's run in its output folder: ``run.json`` (command, options, versions, env id,
policies, seeds, the files the run wrote, its status). Before a run writes, the files that the folder's
previous ``run.json`` lists and that are this command's outputs are removed, so no run's files sit beside
another's; a file no run recorded is never touched."""

from __future__ import annotations

import datetime
import fnmatch
import json
import os
import platform
from pathlib import Path

__all__ = ["RUN_FILE", "finish_run", "previous_run", "start_run", "versions"]

#: The record of the run that last wrote a folder.
RUN_FILE = "run.json"


def versions() -> dict:
    """The versions of Python and of the packages a run's results depend on (``None``: not installed)."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("clarity-gym", "numpy", "gymnasium", "torch", "stable-baselines3"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def previous_run(out: Path) -> dict | None:
    """The ``run.json`` in ``out`` (``None``: none, or not a record)."""
    try:
        record = json.loads((Path(out) / RUN_FILE).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _write(out: Path, record: dict) -> None:
    path = Path(out) / RUN_FILE
    tmp = path.with_name(f".{RUN_FILE}.tmp")
    tmp.write_text(json.dumps(record, indent=2, default=str) + "\n")
    os.replace(tmp, path)


def start_run(out: Path, command: str, outputs: tuple[str, ...], files: list[str], **info) -> dict:
    """Remove the previous run's files (those its ``run.json`` lists whose names match a pattern of
    ``outputs``, e.g. ``("metrics.csv", "*.png")``, plain names in ``out`` only), then write this run's
    ``run.json``: ``command``, ``info`` (options, env id, policies, seeds, ...), :func:`versions`, the
    ``files`` it is writing, ``status: "running"``. Returns the record (for :func:`finish_run`)."""
    out = Path(out)
    old = previous_run(out)
    for name in (old or {}).get("files", []) if isinstance((old or {}).get("files"), list) else []:
        if not isinstance(name, str) or Path(name).name != name or name in (".", "..", RUN_FILE):
            continue
        if any(fnmatch.fnmatchcase(name, p) for p in outputs):
            path = out / name
            if path.is_file() or path.is_symlink():
                path.unlink()
    record = {"command": command, **info, "versions": versions(), "started": _now(), "status": "running",
              "files": list(files)}
    _write(out, record)
    return record


def finish_run(out: Path, record: dict, files: list[str], status: str = "finished", **info) -> dict:
    """Rewrite ``run.json`` with the files the run wrote, its ``status`` and ``info`` (e.g. runs done)."""
    record = {**record, **info, "status": status, "finished": _now(), "files": list(files)}
    _write(out, record)
    return record
