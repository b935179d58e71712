"""Every Python snippet of the README runs as written, from a directory that is not the repository."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)


def test_the_readme_has_its_snippets():
    assert len(SNIPPETS) >= 2


@pytest.mark.parametrize("number", [pytest.param(number, marks=pytest.mark.slow) if "UR5" in snippet else number
                                    for number, snippet in enumerate(SNIPPETS)])  # the UR5 guide: 8 s, make test-slow
def test_a_readme_snippet_runs_from_anywhere(number, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # package data must be found by the package, not by the working directory
    namespace: dict = {}
    exec(compile(SNIPPETS[number], f"README.md snippet {number}", "exec"), namespace)
    if "governor" in namespace:  # the core's snippet: what its comments say
        result = namespace["result"]
        assert result.feasible is True and not result.held
        assert set(result.as_info()) >= {"delta", "binding", "contact_energy_limit", "feasible"}
    if "info" in namespace:  # the env's snippet
        assert set(namespace["info"]) >= {"cerg", "safety"}
