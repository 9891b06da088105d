"""The architecture figures of src/mapweave, counted from its imports (issue 19's measurement).

Three counts, each printed with what makes it up, and exit status 1 unless all three are 0:

- import circles: strongly connected components of more than one module in the graph of
  mapweave's modules (package ``__init__`` modules included) and their imports;
- layer-breaking imports: importer/imported module pairs where a lower layer imports a higher
  one, or one independent sibling imports another (also modules in no layer at all);
- command modules (``mapweave/commands/*.py``) over ``MAX_COMMAND_LINES`` lines.

Imports are read by grimp (import-linter's graph library) from the source, so function-local
imports and ``TYPE_CHECKING`` imports count too. The layering is read from the ``layers``
contract in pyproject.toml's ``[tool.importlinter]``, the one table ``lint-imports`` checks, so
the two cannot drift apart. Run from the repository root: ``python scripts/arch_stats.py``.
"""

from __future__ import annotations

import re
import sys
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "mapweave"
MAX_COMMAND_LINES = 200
INDEPENDENT = "|"
NOT_INDEPENDENT = ":"
FROM_IMPORT = re.compile(r"\s*from\s+(mapweave[\w.]*)\s+import\b")

#: importer -> imported -> where each import statement between them is written
Edges = dict[str, dict[str, list[str]]]


@dataclass(frozen=True)
class Layering:
    """The layers of the contract, lowest first: each layer a tuple of top-level names."""

    layers: tuple[tuple[str, ...], ...]
    independent: tuple[bool, ...]

    def index(self, top: str) -> int | None:
        """The layer of a top-level module name, or None when no layer lists it."""
        for i, layer in enumerate(self.layers):
            if top in layer:
                return i
        return None


@dataclass(frozen=True)
class Offence:
    """One importer -> imported module pair, with where the import is written."""

    importer: str
    imported: str
    why: str
    where: tuple[str, ...]


def read_layering(pyproject: Path) -> Layering:
    """The ``layers`` contract of ``[tool.importlinter]`` (written highest layer first)."""
    config = tomllib.loads(pyproject.read_text(encoding="utf-8"))["tool"]["importlinter"]
    contract = next(c for c in config["contracts"] if c["type"] == "layers")
    if contract.get("containers") not in (None, [PACKAGE], PACKAGE):
        raise SystemExit(f"expected containers = ['{PACKAGE}'], got {contract['containers']!r}")
    layers, independent = [], []
    for raw in reversed(contract["layers"]):
        sep = INDEPENDENT if INDEPENDENT in raw else NOT_INDEPENDENT
        names = tuple(name.strip().strip("()") for name in raw.split(sep))
        layers.append(tuple(n.removeprefix(f"{PACKAGE}.") for n in names))
        independent.append(sep == INDEPENDENT or len(names) == 1)
    return Layering(tuple(layers), tuple(independent))


def build_graph() -> grimp.ImportGraph:
    """mapweave's import graph, every import statement in the source (no cache written)."""
    return grimp.build_graph(PACKAGE, cache_dir=None)


def module_path(module: str) -> str:
    """The source file of a module, relative to the repository root."""
    path = "src/" + module.replace(".", "/")
    return path + ("/__init__.py" if (ROOT / path / "__init__.py").is_file() else ".py")


def import_edges(graph: grimp.ImportGraph) -> Edges:
    """Importer -> imported -> the ``path:line: code`` of each import statement between them.

    ``from mapweave.pkg import sub`` names the submodule but reads it off the package, so it
    runs (and needs) ``pkg/__init__.py`` first: it counts as an import of ``mapweave.pkg`` too,
    which is how a submodule importing through its own package's ``__init__`` makes a circle.
    """
    edges: Edges = {m: {} for m in graph.modules}
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            for d in graph.get_import_details(importer=importer, imported=imported):
                line = f"{module_path(importer)}:{d['line_number']}: {d['line_contents']}"
                edges[importer].setdefault(imported, []).append(line)
                through = FROM_IMPORT.match(d["line_contents"])
                package = through.group(1) if through else None
                if package in edges and package not in (imported, importer):
                    note = f"{line}  (through {package}/__init__)"
                    edges[importer].setdefault(package, []).append(note)
    return edges


def strongly_connected(edges: Edges) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each sorted, largest first."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
    return sorted(components, key=lambda c: (-len(c), c))


def circles(edges: Edges) -> list[list[Offence]]:
    """Each import circle as the imports between its members."""
    found = []
    for component in strongly_connected(edges):
        if len(component) < 2:
            continue
        members = set(component)
        found.append(
            [
                Offence(a, b, "circle", tuple(edges[a][b]))
                for a in component
                for b in sorted(set(edges[a]) & members)
            ]
        )
    return found


def top_level(module: str) -> str | None:
    """The top-level name under mapweave (``io`` for ``mapweave.io.rosbag``); None for root."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def layer_breaks(edges: Edges, layering: Layering) -> list[Offence]:
    """Imports of a higher layer or of an independent sibling, and modules in no layer."""
    found = []
    for importer in sorted(edges):
        low_top = top_level(importer)
        if low_top is None:
            continue  # mapweave/__init__.py: below every layer, imported by all
        low = layering.index(low_top)
        if low is None:
            found.append(Offence(importer, "-", "in no layer", ()))
            continue
        for imported in sorted(edges[importer]):
            high_top = top_level(imported)
            high = None if high_top is None else layering.index(high_top)
            if high_top is None or high_top == low_top or high is None:
                continue  # the root, its own package, or unlisted (reported as importer)
            if high > low:
                why = f"layer {low_top} imports higher layer {high_top}"
            elif high == low and layering.independent[low]:
                why = f"independent siblings {low_top} -> {high_top}"
            else:
                continue
            found.append(Offence(importer, imported, why, tuple(edges[importer][imported])))
    return found


def long_commands(package_dir: Path) -> list[tuple[str, int]]:
    """Command modules over MAX_COMMAND_LINES lines, with their line counts."""
    found = []
    for path in sorted((package_dir / "commands").glob("*.py")):
        lines = len(path.read_text(encoding="utf-8").splitlines())
        if lines > MAX_COMMAND_LINES:
            found.append((str(path.relative_to(ROOT)), lines))
    return found


def show(offences: Iterable[Offence]) -> None:
    """Print each offence and the import statements behind it."""
    for o in offences:
        print(f"    {o.importer} -> {o.imported}  ({o.why})")
        for line in o.where:
            print(f"        {line}")


def main() -> int:
    """Print the three figures and what makes them up; 1 if any is not 0."""
    layering = read_layering(ROOT / "pyproject.toml")
    edges = import_edges(build_graph())
    found_circles = circles(edges)
    breaks = layer_breaks(edges, layering)
    commands = long_commands(ROOT / "src" / PACKAGE)

    print(f"import circles: {len(found_circles)}")
    for i, circle in enumerate(found_circles, 1):
        members = sorted({o.importer for o in circle})
        print(f"  circle {i} ({len(members)} modules): {', '.join(members)}")
        show(circle)
    print(f"layer-breaking imports: {len(breaks)}")
    show(breaks)
    print(f"command modules over {MAX_COMMAND_LINES} lines: {len(commands)}")
    for path, lines in commands:
        print(f"    {path}: {lines} lines")
    return 1 if found_circles or breaks or commands else 0


if __name__ == "__main__":
    sys.exit(main())
