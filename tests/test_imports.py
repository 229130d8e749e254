"""The package's import graph (scripts/check_imports.py): no circles inside core, nothing
imports a higher layer, every module sits in a layer; and the checker itself finds a
circle hidden in a function and an upward import in a made-up package."""
from __future__ import annotations

import importlib.util
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

@pytest.fixture(scope="module")
def checker():
    spec = importlib.util.spec_from_file_location("check_imports",
                                                  ROOT / "scripts" / "check_imports.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod                      # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def findings(checker):
    found = checker.check(ROOT, package="depth_pose")
    print("\n" + checker.format_report(found))          # the whole package's report
    return found


def test_no_circle_inside_core(findings):
    assert not findings.circles_within("core"), sorted(findings.circles_within("core"))


def test_no_circle_anywhere(findings):
    assert not findings.circles, findings.circles


def test_nothing_imports_upward(findings):
    assert not findings.upward, findings.upward


def test_core_imports_only_core(findings):
    out = sorted((a, b) for a, b in findings.edges if a.startswith("core") and not
                 b.startswith("core"))
    assert not out, out


def test_every_module_has_a_layer(findings):
    assert not findings.unknown, findings.unknown
    assert "core.pipeline" in findings.modules and "core.synth.captures" in findings.modules


def test_checker_finds_hidden_circle_and_upward_import(checker, tmp_path):
    """A made-up package: core.a imports core.b at the top, core.b imports core.a inside
    a function (a circle Python only meets when the function runs), core.c imports an
    operator (upward), and ``from . import x`` names a module."""
    pkg = tmp_path / "depth_pose"
    files = {
        "__init__.py": "from . import operators\n",
        "core/__init__.py": "",
        "core/a.py": "from .b import f\n",
        "core/b.py": "def f():\n    from . import a\n    return a\n",
        "core/c.py": "def g():\n    from ..operators import op\n",
        "core/d.py": "from . import c\nimport depth_pose.core.b\n",
        "operators/__init__.py": "",
        "operators/op.py": "from ..core import b\n",
    }
    for name, text in files.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(textwrap.dedent(text))
    found = checker.check(pkg)
    assert found.circles == (("core.a", "core.b"),)
    assert [(a, b) for a, b, *_ in found.upward] == [("core.c", "operators.op")]
    assert {("core.d", "core.c"), ("core.d", "core.b"), ("operators.op", "core.b"),
            ("", "operators")} <= found.edges
    assert checker.main([str(pkg)]) == 1
