"""Provenance records shared by every stage: samm version, git state, time, inputs."""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import platform
import subprocess
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Provenance", "git_describe", "hash_inputs", "samm_version"]


def samm_version() -> str:
    """Return the installed version of the ``samm`` distribution (``"unknown"`` if absent)."""
    try:
        return metadata.version("samm")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare tree
        return "unknown"


def git_describe() -> str:
    """Return ``git describe --always --dirty`` of the source tree, or ``""`` outside git."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def hash_inputs(obj: Any) -> str:
    """Return a short SHA-256 of a JSON-serialisable object (sorted keys)."""
    text = json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass(frozen=True)
class Provenance:
    """Where a result came from.

    Attributes
    ----------
    version
        samm version.
    git
        ``git describe --dirty`` of the source tree ("" when not in git).
    created
        UTC time stamp, ISO 8601.
    python, numpy
        Interpreter and numpy versions.
    settings
        Free-form stage settings (mesh size, element order, tolerances, input hash, ...).
    """

    version: str = field(default_factory=samm_version)
    git: str = field(default_factory=git_describe)
    created: str = field(default_factory=_utc_now)
    python: str = field(default_factory=platform.python_version)
    numpy: str = field(default=np.__version__)
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-serialisable dictionary."""
        return {
            "version": self.version,
            "git": self.git,
            "created": self.created,
            "python": self.python,
            "numpy": self.numpy,
            "settings": dict(self.settings),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Provenance:
        """Inverse of :meth:`to_dict`."""
        return cls(
            version=data["version"],
            git=data["git"],
            created=data["created"],
            python=data["python"],
            numpy=data["numpy"],
            settings=dict(data.get("settings", {})),
        )
