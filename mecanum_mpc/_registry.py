"""Plants by name: the registry that ``simulate(..., plant="name")`` resolves.

A module of no imports, so that the package's root can register the plant of a room above the simulator (the
MuJoCo robot) without loading anything, and the simulator, below that room, can build it without importing it.
A factory takes the robot's parameters (a ``RobotParams``) and returns the plant.
"""

from __future__ import annotations

from typing import Any, Callable

__all__ = ["register_plant", "plant_names", "make_plant"]

_PLANTS: dict[str, Callable[[Any], Any]] = {}


def register_plant(name: str, factory: Callable[[Any], Any]) -> None:
    """Make ``simulate(..., plant=name)`` build its plant as ``factory(controller.model.params)``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"plant name {name!r} must be a non-empty string")
    _PLANTS[name] = factory


def plant_names() -> tuple[str, ...]:
    """The registered plant names."""
    return tuple(_PLANTS)


def make_plant(name: str, params: Any) -> Any:
    """The plant registered as ``name``, built for ``params`` (ValueError naming the known ones)."""
    try:
        factory = _PLANTS[name]
    except (KeyError, TypeError):
        raise ValueError(f"plant={name!r} is not one of: {', '.join(_PLANTS)}") from None
    return factory(params)
