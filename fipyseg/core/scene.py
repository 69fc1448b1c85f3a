"""The validated scene, as every part of a run sees it (made by :func:`fipyseg.scene.validate_scene`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ..physics.mixture import Mixture
from .submodel import STANDARD_GRAVITY


@dataclass
class Scene:
    """A validated scene: plain data, ready for :func:`fipyseg.runner.build_run`.

    Attributes
    ----------
    data
        The resolved scene as nested dicts (what ``scene.toml`` holds).
    geometry
        The geometry at the requested resolution.
    mixture
        The binary mixture.
    warnings
        What is legal but odd in the scene, one line each (the run prints
        them and records them in ``summary.json``).
    """

    data: dict[str, Any]
    geometry: Any
    mixture: Mixture
    resolution: str = "default"
    warnings: list[str] = dataclasses.field(default_factory=list)

    @property
    def name(self) -> str:
        """Scene name."""
        return self.data["scene"]["name"]

    @property
    def gravity(self) -> float:
        """``|g|`` of the scene (m/s^2; g points along -y): ``scene.gravity``."""
        return float(self.data["scene"].get("gravity", STANDARD_GRAVITY))
