"""docs/paper_map.md: the table parses, every function it names exists, every status is in the
legend and no equation of a paper has two rows.

Only the standard library is imported here; the modules the table names are imported when
their names are checked (a name in a torch-only module is skipped when torch is absent).
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "paper_map.md"
COLUMNS = ("paper", "eq. / step", "what the paper does", "implemented by", "status", "notes")
PAPERS = ("000", "003", "004")
NAME = re.compile(r"`(mapweave(?:\.\w+)+)`")
EQUATION = re.compile(r"eq\. (\d+)(?:-(\d+))?")
OPTIONAL = ("torch",)  # extras a named module may need; without them its names are skipped


@dataclass
class Row:
    line: int
    paper: str
    step: str
    names: list[str]  # the implemented-by column's names
    status: str
    note_names: list[str]


def cells(line: str) -> list[str]:
    """The cells of a table row ``| a | b |`` (a cell must not hold a ``|``)."""
    return [c.strip() for c in line.strip().strip("|").split("|")]


def legend(text: str) -> set[str]:
    """The statuses of the table under ``## Legend``."""
    part = text.split("## Legend", 1)[1].split("\n## ", 1)[0]
    rows = [cells(ln) for ln in part.splitlines() if ln.startswith("| ")]
    return {r[0] for r in rows[1:]}  # rows[0] is the header


def table(text: str) -> list[Row]:
    """The rows of the table whose header is :data:`COLUMNS`; ValueError on a malformed row."""
    lines = text.splitlines()
    start = next(
        i for i, ln in enumerate(lines) if ln.startswith("|") and cells(ln) == list(COLUMNS)
    )
    out = []
    for i in range(start + 2, len(lines)):  # skip the header and the |---| line
        ln = lines[i]
        if not ln.startswith("|"):
            break
        c = cells(ln)
        if len(c) != len(COLUMNS):
            raise ValueError(f"line {i + 1}: {len(c)} cells, expected {len(COLUMNS)}")
        out.append(Row(i + 1, c[0], c[1], NAME.findall(c[3]), c[4], NAME.findall(c[5])))
    return out


def equations(step: str) -> list[int]:
    """Equation numbers of an ``eq. N`` or ``eq. N-M`` step, [] for a section or table."""
    m = EQUATION.fullmatch(step)
    if m is None:
        return []
    lo = int(m.group(1))
    return list(range(lo, int(m.group(2) or lo) + 1))


def resolve(dotted: str) -> object:
    """Import the longest module prefix of ``dotted``, then getattr the rest (methods, class
    attributes and numba-jitted functions resolve alike). LookupError when it does not exist;
    ModuleNotFoundError when a module exists but a dependency of it is missing."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        prefix = ".".join(parts[:k])
        try:
            obj = importlib.import_module(prefix)
        except ModuleNotFoundError as e:
            if e.name and (prefix == e.name or prefix.startswith(e.name + ".")):
                continue  # this prefix is not a module: try a shorter one
            raise
        for i in range(k, len(parts)):
            if not hasattr(obj, parts[i]):
                raise LookupError(f"{dotted}: {'.'.join(parts[:i])} has no {parts[i]!r}")
            obj = getattr(obj, parts[i])
        return obj
    raise LookupError(f"{dotted}: no such module")


def problems(text: str) -> list[str]:
    """Everything wrong with a paper map (empty when it is right)."""
    out = []
    statuses = legend(text)
    rows = table(text)
    seen: dict[tuple[str, int], int] = {}
    for r in rows:
        if r.paper not in PAPERS:
            out.append(f"line {r.line}: unknown paper {r.paper!r}")
        if r.status not in statuses:
            out.append(f"line {r.line}: status {r.status!r} not in the legend")
        if not r.names and r.status != "not implemented":
            out.append(f"line {r.line}: no function named for status {r.status!r}")
        for n in equations(r.step):
            if (r.paper, n) in seen:
                out.append(
                    f"line {r.line}: paper {r.paper} eq. {n} also on line {seen[r.paper, n]}"
                )
            seen.setdefault((r.paper, n), r.line)
        for name in r.names + r.note_names:
            try:
                resolve(name)
            except LookupError as e:
                out.append(f"line {r.line}: {e}")
            except ModuleNotFoundError as e:
                if e.name not in OPTIONAL:
                    out.append(f"line {r.line}: {name}: {e}")
    return out


# --------------------------------------------------------------------------- the real table
TEXT = DOC.read_text(encoding="utf-8")
ROWS = table(TEXT)
NAMES = sorted({n for r in ROWS for n in r.names + r.note_names})


def test_every_row_is_well_formed_and_every_status_in_the_legend():
    statuses = legend(TEXT)
    assert statuses == {"faithful", "deviation", "not implemented"}
    assert {r.paper for r in ROWS} == set(PAPERS)
    assert len(ROWS) >= 40
    for r in ROWS:
        assert r.status in statuses, r
        assert r.names or r.status == "not implemented", r


def test_equation_numbers_are_unique_per_paper():
    seen: dict[tuple[str, int], int] = {}
    for r in ROWS:
        for n in equations(r.step):
            assert (r.paper, n) not in seen, f"line {r.line} repeats line {seen[r.paper, n]}"
            seen[r.paper, n] = r.line
    # every numbered equation of the three papers has a row (004 prints no eq. 16-17)
    expected = {"000": set(range(1, 7)), "003": {1, 2, 3}, "004": set(range(1, 16)) | {18, 19, 20}}
    for paper, nums in expected.items():
        assert {n for p, n in seen if p == paper} == nums, paper


@pytest.mark.parametrize("name", NAMES)
def test_named_function_exists(name):
    try:
        resolve(name)
    except ModuleNotFoundError as e:
        if e.name in OPTIONAL:
            pytest.skip(f"{name} needs {e.name}, which is not installed")
        raise


def test_the_real_table_has_no_problems():
    assert problems(TEXT) == []


# --------------------------------------------------------------------------- the checker itself
SMALL = """# a map

## Legend

| status | meaning |
|---|---|
| faithful | as printed |
| not implemented | absent |

## Table

| paper | eq. / step | what the paper does | implemented by | status | notes |
|---|---|---|---|---|---|
| 004 | eq. 18 | occupancy | `mapweave.fusion.em_fusion.fuse_occupancy` | faithful | |
| 004 | eq. 19 | classes | `mapweave.fusion.em_fusion.fuse_class_probz` | faithful | |
| 004 | eq. 9 | map | `mapweave.labels.builtin` | faithful | see `mapweave.nosuchmodule.f` |
| 004 | eq. 17-18 | twice | `mapweave.mapping.semantics._group_reduce` | faithful | |
| 003 | eq. 2 | mcl | `mapweave.localization.mcl.MonteCarloLocalizer.distances` | close enough | |
| 000 | eq. 1 | icp | | faithful | |
"""


def test_checker_finds_wrong_names_statuses_and_repeated_equations():
    found = problems(SMALL)
    assert found == [
        "line 15: mapweave.fusion.em_fusion.fuse_class_probz: "
        "mapweave.fusion.em_fusion has no 'fuse_class_probz'",
        "line 16: mapweave.nosuchmodule.f: mapweave has no 'nosuchmodule'",
        "line 17: paper 004 eq. 18 also on line 14",
        "line 18: status 'close enough' not in the legend",
        "line 19: no function named for status 'faithful'",
    ]


def test_checker_resolves_methods_numba_functions_and_properties():
    assert callable(resolve("mapweave.mapping.voxel_map.SemanticVoxelMap.integrate"))
    assert hasattr(resolve("mapweave.mapping.semantics._group_reduce"), "py_func")  # numba
    assert isinstance(resolve("mapweave.eval.markers.PairError.absolute"), property)
    with pytest.raises(LookupError, match="has no 'integrat'"):
        resolve("mapweave.mapping.voxel_map.SemanticVoxelMap.integrat")


def test_a_row_with_a_pipe_in_a_cell_is_refused():
    bad = SMALL.replace("| occupancy |", "| a | b |")
    with pytest.raises(ValueError, match="line 14: 7 cells"):
        table(bad)


def test_equation_steps():
    assert equations("eq. 11-13") == [11, 12, 13]
    assert equations("eq. 4") == [4]
    assert equations("Table 7") == [] and equations("§3.4 MCL") == []
