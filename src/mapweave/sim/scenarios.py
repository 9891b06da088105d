"""The scenario registry: a scenario name and a seed -> its Scene.

A scenario is a function ``build(seed) -> Scene``: the world (geometry, classes, markers, signs)
and one flight plan per possible agent. The same seed always gives the same scene. Built-in
scenarios: ``urban-canyon`` (default, :mod:`mapweave.sim.canyon`), ``sparse`` and ``garage``
(:mod:`mapweave.sim.garage`), ``residential``
(:mod:`mapweave.sim.residential`: randomized suburban streets driven by cars, the LiDAR
segmenters' training world); what they build and the object builders they share are in
:mod:`mapweave.sim.scene`.
"""

from __future__ import annotations

from collections.abc import Callable

from mapweave.errors import InputError
from mapweave.sim.scene import Scene


def _registry() -> dict[str, Callable[[int], Scene]]:
    from mapweave.sim import canyon, garage, residential

    return {
        "urban-canyon": canyon.build,
        "residential": residential.build,
        "sparse": garage.build_sparse,
        "garage": garage.build_garage,
    }


SCENARIOS = ("urban-canyon", "sparse", "garage", "residential")


def build_scene(name: str, seed: int = 0) -> Scene:
    """The scene of scenario ``name`` for ``seed``."""
    reg = _registry()
    if name not in reg:
        raise InputError(
            f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})", field="scenario"
        )
    scene = reg[name](int(seed))
    scene.world.finalize()
    return scene
