"""The import-layer check: `python -m scripts.deps [--root DIR]` (from the repository root).

Parses every module of `server/`, `sim/` and `mavudp/` with `ast` (imports at module level, inside
functions, and under `if TYPE_CHECKING:`; `importlib.import_module("literal")` too), maps each module to a
layer (LAYERS, bottom to top) and prints the layer order and every edge that breaks the rules:

- upward: a module imports a layer of a higher rank than its own;
- sibling: it imports another layer of its own rank (pipeline, flight and the evaluation metrics are peers
  that never import each other);
- across: the GCS (`server/`) imports the simulator (`sim/`), or the other way round; both may import the
  shared `mavudp/`;
- no layer: a module that no layer names (a new top-level module must be placed in LAYERS).

Type-only imports (under `if TYPE_CHECKING:`) count: they are printed as "type-only" but are violations all
the same. They cost nothing at run time, yet a lower layer that names a type of a higher one still knows
that layer (build_detector(Settings), Limits.from_settings(FlightSettings) are exactly that); the cure is to
own the type below (its own settings model, a Protocol) or move the code up (into server/factory.py).

Exit 0 when every violation is in ALLOWLIST and every ALLOWLIST entry still matches a violation; exit 1
otherwise: a new upward import fails, and so does an entry whose edge is gone (delete it: the list only
shrinks). Tests, benchmarks and scripts are not checked (they may import both sides).
"""

from __future__ import annotations

import argparse
import ast
import sys
import textwrap
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

PACKAGES: tuple[str, ...] = ("server", "sim", "mavudp")  # the top-level packages checked
EXEMPT: frozenset[str] = frozenset({"server"})  # the bare `server` package (an empty __init__): no layer


@dataclass(frozen=True)
class Layer:
    """A layer: its `rank` (imports go to lower ranks only), its `side` and the modules it holds.

    `modules` are dotted names; each holds that module and everything below it; the longest match wins.
    """

    name: str
    rank: int
    side: str  # "gcs", "sim" or "shared"
    modules: tuple[str, ...]
    doc: str = ""


@dataclass(frozen=True)
class Allowed:
    """A known violation, `importer -> imported` (all its lines), and the move that will remove it."""

    importer: str
    imported: str
    reason: str


@dataclass(frozen=True)
class Import:
    """One import statement's edge: `kind` is "runtime", "lazy" (in a function), "type-only" or "dynamic"."""

    importer: str
    imported: str
    path: str  # relative to the root, with "/"
    line: int
    kind: str


@dataclass(frozen=True)
class Violation:
    """An import that breaks a rule (`rule`: "upward", "sibling", "across" or "no layer")."""

    edge: Import
    src: str  # the importer's layer name ("?" when it has none)
    dst: str  # the imported module's layer name ("?" when it has none)
    rule: str


@dataclass
class Report:
    """The outcome of a check: new violations, allowlisted ones, stale entries, modules in no layer."""

    layers: Sequence[Layer]
    new: list[Violation]
    allowed: list[tuple[Violation, Allowed]]
    stale: list[Allowed]
    unplaced: list[tuple[str, str]]  # (module, path)

    @property
    def ok(self) -> bool:
        """True when nothing new, nothing stale and every module has a layer."""
        return not (self.new or self.stale or self.unplaced)


EVAL = "server.evaluation"
MISSION_PARTS = (
    "mission",
    "mission_state",
    "mission_camera",
    "follow",
    "runs",
    "vision_loop",
    "target_ground",
    "loop_thread",
    "viz",
    "truth",
)
# helpers the mission shares with the entry points (api, eval-runs, cli)
HELPERS = ("hub", "trajectory_buffer", "gc_watch", "stall_watch", "pictures", "eventlog")
LAYERS: tuple[Layer, ...] = (
    Layer("mavudp", 0, "shared", ("mavudp",), "MAVLink 2 over UDP, shared by tar-sim and the GCS"),
    Layer("pipeline", 1, "gcs", ("server.pipeline",), "vision; knows nothing of flight, web or sim"),
    Layer("flight", 1, "gcs", ("server.flight",), "vehicle, servo, offboard; knows nothing of vision or web"),
    Layer("metrics", 1, "gcs", (EVAL,), "evaluation metrics: dtw, resample, records, ground, score"),
    Layer("settings", 2, "gcs", ("server.settings",), "composes the layers' settings models"),
    Layer("mavcam", 2, "gcs", ("server.mavcam",), "the GCS as a MAVLink camera (QGroundControl)"),
    Layer("factory", 3, "gcs", ("server.factory",), "builders: settings -> sources, sessions, offboard"),
    Layer(
        "mission",
        4,
        "gcs",
        tuple(f"server.{m}" for m in (*MISSION_PARTS, *HELPERS)),
        "mission.py and the parts it wires or shares with the entry points",
    ),
    Layer("experiments", 5, "gcs", ("server.experiments",), "headless flights: a Mission against tar-sim"),
    Layer("api", 5, "gcs", ("server.api",), "FastAPI routers, thin, over the mission"),
    Layer("app", 6, "gcs", ("server.app",), "create_app(settings)"),
    Layer("cli", 7, "gcs", ("server.cli", "server.commands"), "tar-gcs and its subcommands"),
    Layer("sim", 1, "sim", ("sim",), "tar-sim; the GCS never imports it"),
)

# Known violations, each with the move that removes it (the list only shrinks; empty since issue 15).
ALLOWLIST: tuple[Allowed, ...] = ()


def module_name(root: Path, path: Path) -> str:
    """The dotted module name of `path` (a .py file under `root`): server/api/__init__.py -> server.api."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def find_modules(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    """Every module of `packages` under `root`: dotted name -> file."""
    found: dict[str, Path] = {}
    for pkg in packages:
        base = root / pkg
        if base.is_dir():
            for path in sorted(base.rglob("*.py")):
                if "__pycache__" not in path.parts:
                    found[module_name(root, path)] = path
        elif (root / f"{pkg}.py").is_file():
            found[pkg] = root / f"{pkg}.py"
    return found


def _is_type_checking(test: ast.expr) -> bool:
    """True for `TYPE_CHECKING` and `typing.TYPE_CHECKING` (or any `x.TYPE_CHECKING`)."""
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    return isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"


class _Collector(ast.NodeVisitor):
    """Collects a module's imports of the checked packages, with the context each was made in."""

    def __init__(self, module: str, is_package: bool, known: set[str], packages: tuple[str, ...]) -> None:
        self.module, self.is_package, self.known, self.packages = module, is_package, known, packages
        self.depth = 0  # functions we are inside
        self.typing = 0  # `if TYPE_CHECKING:` bodies we are inside
        self.found: list[tuple[str, int, str]] = []  # (imported, line, kind)

    def _kind(self) -> str:
        return "type-only" if self.typing else "lazy" if self.depth else "runtime"

    def _add(self, name: str, line: int, kind: str | None = None) -> None:
        if name.split(".")[0] in self.packages:
            self.found.append((name, line, kind or self._kind()))

    def _function(self, node: ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function  # noqa: N815

    def visit_If(self, node: ast.If) -> None:
        """The body of `if TYPE_CHECKING:` is type-only; its else branch runs."""
        if not _is_type_checking(node.test):
            self.generic_visit(node)
            return
        self.typing += 1
        for stmt in node.body:
            self.visit(stmt)
        self.typing -= 1
        for stmt in node.orelse:
            self.visit(stmt)

    def visit_Import(self, node: ast.Import) -> None:
        """`import a.b.c` is an edge to a.b.c."""
        for alias in node.names:
            self._add(alias.name, node.lineno)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        """`from a.b import c`: an edge to a.b.c where that is a module, else to a.b; relative ones too."""
        base = node.module or ""
        if node.level:
            parts = self.module.split(".") if self.is_package else self.module.split(".")[:-1]
            parts = parts[: len(parts) - (node.level - 1)]
            base = ".".join([*parts, *([node.module] if node.module else [])])
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            self._add(sub if sub in self.known else base, node.lineno)

    def visit_Call(self, node: ast.Call) -> None:
        """importlib.import_module("a.b") / __import__("a.b") with a literal name."""
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
        if name in ("import_module", "__import__") and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                self._add(arg.value, node.lineno, "dynamic")
        self.generic_visit(node)


def find_imports(root: Path, modules: dict[str, Path], packages: tuple[str, ...] = PACKAGES) -> list[Import]:
    """Every import, by any module in `modules`, of a module of `packages`."""
    known = set(modules)
    edges: list[Import] = []
    for mod, path in sorted(modules.items()):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        collector = _Collector(mod, path.name == "__init__.py", known, packages)
        collector.visit(tree)
        rel = path.relative_to(root).as_posix()
        found = dict.fromkeys(collector.found)  # `from a import b, c` is one edge to a, not two
        edges.extend(Import(mod, name, rel, line, kind) for name, line, kind in found)
    return edges


def layer_of(module: str, layers: Sequence[Layer] = LAYERS) -> Layer | None:
    """The layer holding `module`: the one with the longest matching entry; None when none does."""
    best: tuple[int, Layer] | None = None
    for layer in layers:
        for entry in layer.modules:
            if (module == entry or module.startswith(entry + ".")) and (best is None or len(entry) > best[0]):
                best = (len(entry), layer)
    return best[1] if best else None


def rule_broken(src: Layer, dst: Layer) -> str | None:
    """Which rule an import from layer `src` into layer `dst` breaks, or None when it is allowed."""
    if src.name == dst.name:
        return None
    if src.side != dst.side and dst.side != "shared":
        return "across"
    if dst.rank > src.rank:
        return "upward"
    if dst.rank == src.rank:
        return "sibling"
    return None


def find_violations(
    edges: Iterable[Import], layers: Sequence[Layer] = LAYERS, exempt: frozenset[str] = EXEMPT
) -> list[Violation]:
    """The edges that break a rule (an imported project module in no layer counts as "no layer")."""
    out: list[Violation] = []
    for edge in edges:
        if edge.importer in exempt or edge.imported in exempt:
            continue
        src, dst = layer_of(edge.importer, layers), layer_of(edge.imported, layers)
        if src is None:
            continue  # reported once, as an unplaced module
        if dst is None:
            out.append(Violation(edge, src.name, "?", "no layer"))
        elif rule := rule_broken(src, dst):
            out.append(Violation(edge, src.name, dst.name, rule))
    return out


def check(
    root: Path,
    layers: Sequence[Layer] = LAYERS,
    allowlist: Sequence[Allowed] = ALLOWLIST,
    packages: tuple[str, ...] = PACKAGES,
) -> Report:
    """Check the tree under `root` against `layers`, with `allowlist` as the known violations."""
    modules = find_modules(root, packages)
    violations = find_violations(find_imports(root, modules, packages), layers)
    by_edge = {(a.importer, a.imported): a for a in allowlist}
    new: list[Violation] = []
    allowed: list[tuple[Violation, Allowed]] = []
    for v in violations:
        entry = by_edge.get((v.edge.importer, v.edge.imported))
        if entry is None:
            new.append(v)
        else:
            allowed.append((v, entry))
    used = {(v.edge.importer, v.edge.imported) for v, _ in allowed}
    stale = [a for a in allowlist if (a.importer, a.imported) not in used]
    unplaced = [
        (mod, path.relative_to(root).as_posix())
        for mod, path in sorted(modules.items())
        if mod not in EXEMPT and layer_of(mod, layers) is None
    ]
    return Report(list(layers), new, allowed, stale, unplaced)


def _edge_line(v: Violation) -> str:
    e = v.edge
    kind = "" if e.kind == "runtime" else f", {e.kind}"
    return f"{e.importer} -> {e.imported} ({v.src} -> {v.dst}: {v.rule}{kind}), {e.path}:{e.line}"


def format_report(report: Report) -> str:
    """The layer table, then the violations (new, then allowlisted), stale entries and the verdict."""
    lines = ["Layers, bottom to top (a module imports its own layer and lower ranks of its side, or shared;"]
    lines.append("never a layer above it, a peer of its rank, or the other side; the longest name wins):")
    lines.append(f"  {'rank':<5}{'layer':<11}{'side':<8}modules")
    for layer in sorted(report.layers, key=lambda lay: (lay.side == "sim", lay.rank)):
        mods = textwrap.wrap(", ".join(layer.modules), 80) or [""]
        lines.append(f"  {layer.rank:<5}{layer.name:<11}{layer.side:<8}{mods[0]}")
        lines.extend(f"  {'':<24}{more}" for more in mods[1:])
    lines.append("")
    lines.append(f"New violations: {len(report.new)}")
    lines.extend(f"  {_edge_line(v)}" for v in report.new)
    lines.append(f"Allowlisted violations: {len(report.allowed)}")
    for v, entry in report.allowed:
        lines.append(f"  {_edge_line(v)}")
        lines.append(f"      until: {entry.reason}")
    if report.stale:
        lines.append(f"Stale allowlist entries (the edge is gone: delete them): {len(report.stale)}")
        lines.extend(f"  {a.importer} -> {a.imported} ({a.reason})" for a in report.stale)
    if report.unplaced:
        lines.append(f"Modules in no layer (add them to LAYERS in scripts/deps.py): {len(report.unplaced)}")
        lines.extend(f"  {mod} ({path})" for mod, path in report.unplaced)
    lines.append("")
    lines.append("OK" if report.ok else "FAIL")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None, allowlist: Sequence[Allowed] = ALLOWLIST) -> int:
    """Run the check on --root (default: the repository this file is in); 0 when clean, 1 otherwise."""
    parser = argparse.ArgumentParser(prog="python -m scripts.deps", description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
    args = parser.parse_args(argv)
    report = check(args.root.resolve(), allowlist=allowlist)
    print(format_report(report))
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
