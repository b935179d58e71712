"""The layout's rules, read from the source: module and function sizes, dispatch on exact classes in one module
only, and the envs and the training layer using the core's public seam, not its fast paths' modules."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cerg_gym", "envs", "training")
MODULE_LINES, FUNCTION_LINES = 400, 120
# the fast paths' own modules: the layers above reach them through the registry and the core's public names
FAST_PATH_MODULES = ("cerg_gym.prediction.chain_kernel", "cerg_gym.margins.fused", "cerg_gym.prediction.rollout")
# a path picked by an object's exact class: ``type(x) is C``, ``in``, ``==`` and their negations (an
# overridden method's check, ``type(self).method is Base.method``, is not one)
EXACT_CLASS = re.compile(r"\btype\([^()]*\)\s*(is not|is|not in|in|==|!=)\s")


def _sources():
    return sorted(path for package in PACKAGES for path in (ROOT / package).rglob("*.py"))


def _compiled(node: ast.FunctionDef) -> bool:
    names = {ast.unparse(decorator).split("(")[0].split(".")[-1] for decorator in node.decorator_list}
    return bool(names & {"exact_jit", "fast_jit", "_jit", "njit", "jit"})


def test_no_module_is_over_400_lines():
    too_long = [f"{path.relative_to(ROOT)}: {lines}" for path in _sources()
                if (lines := path.read_text().count("\n")) > MODULE_LINES]
    assert not too_long, too_long


def test_no_function_is_over_120_lines_but_a_compiled_kernel_that_says_why():
    too_long = []
    for path in _sources():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                excused = _compiled(node) and "Over 120 lines" in (ast.get_docstring(node) or "")
                if length > FUNCTION_LINES and not excused:
                    too_long.append(f"{path.relative_to(ROOT)}::{node.name}: {length}")
    assert not too_long, too_long


def test_dispatch_on_exact_classes_is_the_registrys_alone():
    """``type(x) is`` / ``type(x) in`` picks a path by a law's or constraint's exact class: only
    ``cerg_gym/registry.py`` may, and it does not either (it asks whether a class defines its compiled form)."""
    found = [f"{path.relative_to(ROOT)}:{number}" for path in _sources() if path != ROOT / "cerg_gym" / "registry.py"
             for number, line in enumerate(path.read_text().splitlines(), 1) if EXACT_CLASS.search(line)]
    assert not found, found


@pytest.mark.parametrize("layer", ("envs", "training"))
def test_the_layers_above_the_core_import_none_of_its_fast_path_modules(layer):
    imported = []
    for path in sorted((ROOT / layer).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            imported += [f"{path.relative_to(ROOT)}: {name}" for name in names if name in FAST_PATH_MODULES]
    assert not imported, imported


def test_the_rules_catch_what_they_are_for():
    """The checks can fail: a long plain function is not excused, a long compiled one only with its reason,
    and an exact-class dispatch is found where an isinstance or an override check is not."""
    plain = ast.parse("def f():\n" + "    x = 1\n" * 130).body[0]
    assert plain.end_lineno - plain.lineno + 1 > FUNCTION_LINES and not _compiled(plain)
    kernel = ast.parse("@exact_jit\ndef f():\n    \"\"\"Over 120 lines, because.\"\"\"\n" + "    x = 1\n" * 130).body[0]
    assert _compiled(kernel) and "Over 120 lines" in ast.get_docstring(kernel)
    for dispatch in ("if type(law) is JointPD:", "type(c) in KINDS", "if type(x) == Box:", "type(c) not in KINDS"):
        assert EXACT_CLASS.search(dispatch), dispatch
    for fine in ("isinstance(law, JointPD)", "type(self)._contact is ArmContactEnv._contact", "type(law).__name__"):
        assert not EXACT_CLASS.search(fine), fine
