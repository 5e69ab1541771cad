"""The import-layer check (scripts/deps.py): the real tree passes; upward, sibling, GCS->sim imports,
modules in no layer and stale allowlist entries fail."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from scripts import deps

ROOT = Path(__file__).resolve().parent.parent


def write_tree(root: Path, files: dict[str, str]) -> Path:
    """Write `files` (relative path -> source) under `root`, with the packages' empty __init__.py files."""
    for rel, text in files.items():
        path = root / rel
        for parent in path.relative_to(root).parents:
            if parent != Path("."):
                init = root / parent / "__init__.py"
                init.parent.mkdir(parents=True, exist_ok=True)
                init.touch()
        path.write_text(text, encoding="utf-8")
    return root


CLEAN = {
    "server/settings.py": "from server.pipeline.types import Box\n",
    "server/pipeline/types.py": "Box = tuple\n",
    "server/flight/types.py": "import mavudp.link\n",
    "server/mission.py": "from server.settings import Box\nfrom server.flight import types\n",
    # evaluation orchestration sits above the mission
    "server/experiments/suite.py": "def run():\n    from server.mission import Box\n",
    "mavudp/link.py": "",
    "sim/world.py": "from mavudp import link\n",
}


def edges(report: deps.Report) -> set[tuple[str, str, str, str]]:
    """The new violations as (importer, imported, rule, kind)."""
    return {(v.edge.importer, v.edge.imported, v.rule, v.edge.kind) for v in report.new}


def test_the_real_tree_passes_with_its_allowlist() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "scripts.deps"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.rstrip().endswith("OK")
    assert "rank" in run.stdout
    assert "New violations: 0" in run.stdout


def test_every_allowlist_entry_names_its_move() -> None:
    assert len({(a.importer, a.imported) for a in deps.ALLOWLIST}) == len(deps.ALLOWLIST)
    for entry in deps.ALLOWLIST:
        assert entry.reason.strip()
        assert "\n" not in entry.reason


def test_a_clean_fake_tree_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = write_tree(tmp_path, CLEAN)
    report = deps.check(root, allowlist=())
    assert report.ok, deps.format_report(report)
    assert deps.main(["--root", str(root)], allowlist=()) == 0
    assert capsys.readouterr().out.rstrip().endswith("OK")


def test_an_upward_import_fails(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = write_tree(tmp_path, {**CLEAN, "server/pipeline/models.py": "from server.settings import Box\n"})
    report = deps.check(root, allowlist=())
    assert edges(report) == {("server.pipeline.models", "server.settings", "upward", "runtime")}
    assert deps.main(["--root", str(root)], allowlist=()) == 1
    out = capsys.readouterr().out
    edge = "server.pipeline.models -> server.settings (pipeline -> settings: upward)"
    assert f"{edge}, server/pipeline/models.py:1" in out
    assert out.rstrip().endswith("FAIL")


def test_type_only_lazy_and_relative_upward_imports_fail(tmp_path: Path) -> None:
    root = write_tree(
        tmp_path,
        {
            **CLEAN,
            "server/pipeline/detect.py": (
                "from typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n"
                "    from server.settings import Settings\n"
                "def build():\n"
                "    from .. import mission\n"
                "    import importlib\n"
                "    return importlib.import_module('server.factory')\n"
            ),
            "server/factory.py": "",
        },
    )
    assert edges(deps.check(root, allowlist=())) == {
        ("server.pipeline.detect", "server.settings", "upward", "type-only"),
        ("server.pipeline.detect", "server.mission", "upward", "lazy"),
        ("server.pipeline.detect", "server.factory", "upward", "dynamic"),
    }


def test_pipeline_and_flight_never_import_each_other(tmp_path: Path) -> None:
    root = write_tree(
        tmp_path, {**CLEAN, "server/flight/servo.py": "from server.pipeline.types import Box\n"}
    )
    assert edges(deps.check(root, allowlist=())) == {
        ("server.flight.servo", "server.pipeline.types", "sibling", "runtime")
    }


def test_the_gcs_importing_the_simulator_fails_even_lazily(tmp_path: Path) -> None:
    root = write_tree(
        tmp_path,
        {
            **CLEAN,
            "server/experiments/suite.py": "def image():\n    from sim.world import link\n",
            "sim/vehicle.py": "import server.flight.types\n",
        },
    )
    report = deps.check(root, allowlist=())
    assert edges(report) == {
        ("server.experiments.suite", "sim.world", "across", "lazy"),
        ("sim.vehicle", "server.flight.types", "across", "runtime"),
    }
    assert not report.ok


def test_an_allowlisted_violation_passes_and_a_stale_entry_fails(tmp_path: Path) -> None:
    root = write_tree(tmp_path, {**CLEAN, "server/pipeline/models.py": "from server.settings import Box\n"})
    known = deps.Allowed("server.pipeline.models", "server.settings", "ModelSettings moves into pipeline")
    report = deps.check(root, allowlist=(known,))
    assert report.ok, deps.format_report(report)
    assert [v.edge.line for v, _ in report.allowed] == [1]

    (root / "server/pipeline/models.py").write_text("from server.pipeline.types import Box\n")
    report = deps.check(root, allowlist=(known,))
    assert report.stale == [known]
    assert not report.ok
    assert "Stale allowlist entries" in deps.format_report(report)
    assert deps.main(["--root", str(root)], allowlist=(known,)) == 1


def test_a_module_in_no_layer_fails(tmp_path: Path) -> None:
    root = write_tree(
        tmp_path, {**CLEAN, "server/newthing.py": "", "server/api/x.py": "import server.newthing\n"}
    )
    report = deps.check(root, allowlist=())
    assert report.unplaced == [("server.newthing", "server/newthing.py")]
    assert edges(report) == {("server.api.x", "server.newthing", "no layer", "runtime")}
    assert not report.ok


@pytest.mark.parametrize(
    ("module", "layer"),
    [
        ("server.evaluation.dtw", "metrics"),
        ("server.evaluation.records", "metrics"),
        ("server.experiments.runner", "experiments"),
        ("server.experiments.suite", "experiments"),
        ("server.pipeline.session", "pipeline"),
        ("server.commands.fly", "cli"),
        ("sim.world", "sim"),
        ("mavudp.link", "mavudp"),
    ],
)
def test_layer_of_takes_the_longest_match(module: str, layer: str) -> None:
    found = deps.layer_of(module)
    assert found is not None
    assert found.name == layer
