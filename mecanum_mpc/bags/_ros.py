"""The one place that imports the optional ``rosbags`` package: a clear error when it is missing, and the standard
ROS 2 message definitions every bag here is written and read with."""

from __future__ import annotations

import functools
from typing import Any

__all__ = ["typestore", "require", "EXTRA"]

#: What to install for bags.
EXTRA = "pip install 'mecanum_mpc[ros]'"


@functools.lru_cache(maxsize=1)
def typestore() -> Any:
    """The standard message definitions of ROS 2 Humble (those of every topic a run uses are the same in later
    releases)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ImportError(f"ROS 2 bags need the optional rosbags package: {EXTRA}") from None
    return get_typestore(Stores.ROS2_HUMBLE)


def require() -> None:
    """Nothing when bags can be read and written; else the ImportError that says what to install."""
    typestore()


def writer(path: Any, storage: str) -> Any:
    """A rosbags bag writer of a new folder ``path`` in storage ``"mcap"`` or ``"sqlite3"``."""
    typestore()  # the clear error first
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    return Writer(path, version=8, storage_plugin=plugin)


def any_reader(path: Any) -> Any:
    """A rosbags reader of the bag at ``path`` (a folder, or a single ``.mcap`` or ``.db3`` file)."""
    from rosbags.highlevel import AnyReader

    return AnyReader([path], default_typestore=typestore())
