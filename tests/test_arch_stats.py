"""scripts/arch_stats.py, the issue-19 architecture figures, on small hand-made import graphs.

The script is what `make lint` runs after lint-imports; these tests pin what it counts: import
circles (also the ones closed through a package ``__init__``), imports that break the layering
of pyproject.toml's import-linter contract, and the layering read from that contract.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

grimp = pytest.importorskip("grimp")

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "arch_stats.py"


@pytest.fixture(scope="module")
def stats():
    spec = importlib.util.spec_from_file_location("arch_stats", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


def _graph(imports: list[tuple[str, str, str]]) -> grimp.ImportGraph:
    """A graph of (importer, imported, line written) imports, with every parent package."""
    g = grimp.ImportGraph()
    for importer, imported, _ in imports:
        for name in (importer, imported):
            parts = name.split(".")
            for k in range(1, len(parts) + 1):
                g.add_module(".".join(parts[:k]))
    for k, (importer, imported, line) in enumerate(imports, 1):
        g.add_import(importer=importer, imported=imported, line_number=k, line_contents=line)
    return g


def test_strongly_connected_finds_each_circle_once(stats):
    edges = {"a": {"b": []}, "b": {"c": []}, "c": {"a": []}, "d": {"a": []}, "e": {"e": []}}
    assert stats.strongly_connected(edges)[:1] == [["a", "b", "c"]]
    assert sorted(len(c) for c in stats.strongly_connected(edges)) == [1, 1, 3]


def test_a_circle_through_the_package_init_counts(stats):
    # odometry/__init__ imports lio, lio imports local_map, local_map reads plane_cost off the
    # package: a circle although no line names mapweave.odometry on its own
    g = _graph(
        [
            ("mapweave.odometry", "mapweave.odometry.lio", "from mapweave.odometry.lio import L"),
            (
                "mapweave.odometry.lio",
                "mapweave.odometry.local_map",
                "from mapweave.odometry.local_map import M",
            ),
            (
                "mapweave.odometry.local_map",
                "mapweave.odometry.plane_cost",
                "from mapweave.odometry import plane_cost",
            ),
        ]
    )
    found = stats.circles(stats.import_edges(g))
    assert len(found) == 1
    assert {o.importer for o in found[0]} == {
        "mapweave.odometry",
        "mapweave.odometry.lio",
        "mapweave.odometry.local_map",
    }
    g2 = _graph(
        [
            ("mapweave.odometry", "mapweave.odometry.lio", "from mapweave.odometry.lio import L"),
            (
                "mapweave.odometry.lio",
                "mapweave.odometry.local_map",
                "from mapweave.odometry.local_map import M",
            ),
            (
                "mapweave.odometry.local_map",
                "mapweave.odometry.plane_cost",
                "import mapweave.odometry.plane_cost as plane_cost",
            ),
        ]
    )
    assert stats.circles(stats.import_edges(g2)) == []


def test_layer_breaks(stats):
    layering = stats.read_layering(SCRIPT.parent.parent / "pyproject.toml")
    g = _graph(
        [
            (
                "mapweave.pipeline.agent",
                "mapweave.eval.trajectory",
                "from mapweave.eval.trajectory import ate",
            ),
            ("mapweave.eval.trajectory", "mapweave.geometry", "from mapweave.geometry import inv"),
            ("mapweave.learning.data", "mapweave.ui.export", "from mapweave.ui.export import x"),
            (
                "mapweave.eval.trajectory",
                "mapweave.localization.mcl",
                "from mapweave.localization.mcl import y",
            ),
            ("mapweave.newpkg.mod", "mapweave.errors", "from mapweave.errors import InputError"),
            ("mapweave.io.kitti", "mapweave", "from mapweave import FORMAT_VERSION"),
        ]
    )
    found = {
        (o.importer, o.imported): o.why for o in stats.layer_breaks(stats.import_edges(g), layering)
    }
    assert found == {
        (
            "mapweave.pipeline.agent",
            "mapweave.eval.trajectory",
        ): "layer pipeline imports higher layer eval",
        ("mapweave.learning.data", "mapweave.ui.export"): "independent siblings learning -> ui",
        (
            "mapweave.eval.trajectory",
            "mapweave.localization.mcl",
        ): "independent siblings eval -> localization",
        ("mapweave.newpkg", "-"): "in no layer",
        ("mapweave.newpkg.mod", "-"): "in no layer",
    }


def test_the_layering_is_the_contracts_lowest_first(stats):
    layering = stats.read_layering(SCRIPT.parent.parent / "pyproject.toml")
    assert layering.layers[0] == ("errors",) and layering.layers[-1] == ("__main__",)
    assert layering.index("odometry") == layering.index("fusion") < layering.index("pipeline")
    assert all(layering.independent)
