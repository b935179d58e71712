"""``cerg_gym.compiled.recompile_with``: numba's disk cache of a function sees its own file only, so a kernel
calling another module's compiled function would run that function's old machine code after an edit. The
guard flushes the caller's cache when the callees' source changes, in fresh interpreters as a user's edit
meets them."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from cerg_gym.compiled import AVAILABLE

CALLER = textwrap.dedent("""
    import numba
    from cerg_gym.compiled import recompile_with
    import callee
    from callee import step

    @numba.njit(cache=True)
    def twice(x):
        return step(step(x))

    {guard}
    print(twice(1.0))
""")


def _run(folder) -> str:
    done = subprocess.run([sys.executable, "caller.py"], cwd=folder, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@pytest.mark.skipif(not AVAILABLE, reason="numba's cache")
@pytest.mark.parametrize("guarded", (True, False))
def test_a_change_of_a_callee_recompiles_the_kernel_that_declares_it(tmp_path, guarded):
    guard = "recompile_with((twice,), callee)" if guarded else ""
    (tmp_path / "caller.py").write_text(CALLER.format(guard=guard))
    callee = tmp_path / "callee.py"
    callee.write_text("import numba\n\n@numba.njit(cache=True)\ndef step(x):\n    return x + 1.0\n")
    assert _run(tmp_path) == "3.0"
    callee.write_text("import numba\n\n@numba.njit(cache=True)\ndef step(x):\n    return x + 10.0\n")
    # with the guard the edit takes effect; without it numba runs the cached old code (what the guard is for)
    assert _run(tmp_path) == ("21.0" if guarded else "3.0")
