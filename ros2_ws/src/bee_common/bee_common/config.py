"""Where the stack's ``config/`` directory is, whatever the current directory.

Looked up in this order: the environment variable ``BEE_CONFIG_DIR``; the installed share directory
of ``bee_common`` (``share/bee_common/config``, installed by its setup.py); the first ``config/``
found walking up from this file (a source checkout). Paths inside the parameter files and graph
descriptions (``config/robot.yaml``, ``config/graphs/...``) are relative to :func:`config_root`,
the directory holding ``config/``.
"""
from __future__ import annotations

import os
from pathlib import Path

ENV = "BEE_CONFIG_DIR"
_MARKER = "campaign.yaml"   # a file every config/ has


class ConfigNotFound(FileNotFoundError):
    """No config/ directory anywhere this module looks."""


def _share_config() -> Path | None:
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory("bee_common")) / "config"
    except PackageNotFoundError:
        return None


def config_dir() -> Path:
    """The ``config/`` directory (ConfigNotFound naming the places looked at when there is none)."""
    env = os.environ.get(ENV)
    if env:
        d = Path(env)
        if not (d / _MARKER).is_file():
            raise ConfigNotFound(f"{ENV}={env}: no {_MARKER} there")
        return d
    share = _share_config()
    if share is not None and (share / _MARKER).is_file():
        return share
    for parent in Path(__file__).resolve().parents:
        if (parent / "config" / _MARKER).is_file():
            return parent / "config"
    raise ConfigNotFound(f"no config/ directory: set {ENV}, install bee_common, or run from a checkout")


def config_root() -> Path:
    """The directory holding ``config/``: what relative paths such as ``config/robot.yaml`` start from."""
    return config_dir().parent


def resolve(path: str | Path) -> Path:
    """``path`` itself when absolute or existing from the current directory, else under :func:`config_root`."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return config_root() / p
