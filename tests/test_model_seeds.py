"""Issue 16 item 7: no shipped model was trained on a world seed that the demo, the bench or
the tests fly.

Each shipped model's JSON names the scenario and the world seeds of its training data
(``training.scenario``, ``training.world_seeds``: training and validation worlds). The seeds
flown come from the code that flies them, not from a list kept here: the defaults of
``mapweave demo --seed`` and ``mapweave simulate`` (``sim.seed``), the ``SEED`` constants of the
benchmarks and tests, and every literal ``build_scene("<scenario>", N)`` in tests/ and bench/.
A seed constant is taken as flown in every scenario (its file may fly several).
"""

from __future__ import annotations

import inspect
import json
import re
from importlib import resources
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = ("urban-canyon", "garage", "residential", "sparse")

#: Files whose literal seeds fly no model: they only check that a seed's world is
#: deterministic and differs from another seed's (test_sim_world: seeds 3 and 4).
NO_MODEL = {"test_sim_world.py"}


def _models() -> dict[str, dict]:
    folder = Path(str(resources.files("mapweave") / "models"))
    return {p.name: json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))}


def _flown() -> set[tuple[str, int]]:
    from mapweave.commands.demo import demo_command
    from mapweave.config import SimConfig

    demo_seed = inspect.signature(demo_command).parameters["seed"].default
    flown = {("urban-canyon", int(demo_seed)), (SimConfig().scenario, SimConfig().seed)}
    literal = re.compile(r'build_scene\(\s*"([\w-]+)"\s*,\s*(\d+)\s*\)')
    constant = re.compile(r"^(?:TEST_)?SEED\s*=\s*(\d+)", re.M)
    for f in [*REPO.glob("tests/**/*.py"), *REPO.glob("bench/**/*.py")]:
        if f.name in NO_MODEL or f.name == Path(__file__).name:
            continue
        text = f.read_text(encoding="utf-8")
        flown |= {(s, int(n)) for s, n in literal.findall(text)}
        flown |= {(s, int(n)) for n in constant.findall(text) for s in SCENARIOS}
    return flown


def test_every_shipped_model_names_its_training_worlds():
    models = _models()
    assert len(models) >= 8  # the image, LiDAR and detector models of the package
    for name, meta in models.items():
        tr = meta.get("training")
        assert isinstance(tr, dict), f"{name}: no training record"
        assert tr.get("scenario") in SCENARIOS, f"{name}: training.scenario {tr.get('scenario')}"
        seeds = tr.get("world_seeds")
        assert isinstance(seeds, list) and seeds, f"{name}: training.world_seeds missing"
        assert all(isinstance(s, int) and s >= 0 for s in seeds), name


def test_the_seeds_flown_include_the_known_ones():
    """The scan finds what the demo, the bench and the tests are known to fly (so an empty scan
    cannot pass the check below)."""
    flown = _flown()
    assert ("urban-canyon", 0) in flown  # demo default, tests' missions
    assert ("urban-canyon", 11) in flown  # bench_segmentation, bench_imageseg, bench_detector
    assert ("urban-canyon", 23) in flown  # test_imageseg, test_detector_builtin
    assert ("residential", 23) in flown  # test_simdata_randomize


@pytest.mark.parametrize("name", sorted(_models()))
def test_no_model_was_trained_on_a_flown_world(name):
    tr = _models()[name]["training"]
    trained = {(tr["scenario"], int(s)) for s in tr["world_seeds"]}
    overlap = sorted(trained & _flown())
    assert not overlap, f"{name} was trained on worlds the demo/bench/tests fly: {overlap}"


def test_the_check_would_catch_an_overlap(tmp_path):
    """The comparison itself, on a made-up model trained on the demo's world."""
    tr = {"scenario": "urban-canyon", "world_seeds": [0, 1]}
    trained = {(tr["scenario"], s) for s in tr["world_seeds"]}
    assert trained & _flown() == {("urban-canyon", 0)}
