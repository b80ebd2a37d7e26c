from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from prefmoe.cli.threads import default_thread_environment, set_threads
from prefmoe.errors import PrefMoEError


def test_the_default_environment_asks_openmp_for_a_passive_wait_policy() -> None:
    environ: dict[str, str] = {}
    default_thread_environment(environ)
    assert environ == {"OMP_WAIT_POLICY": "PASSIVE"}


def test_a_wait_policy_the_user_set_is_kept() -> None:
    environ = {"OMP_WAIT_POLICY": "ACTIVE"}
    default_thread_environment(environ)
    assert environ["OMP_WAIT_POLICY"] == "ACTIVE"


def test_main_sets_the_policy_before_a_command_imports_torch() -> None:
    # libgomp reads OMP_WAIT_POLICY once, when torch loads it: record what the environment held at that moment.
    script = textwrap.dedent("""
        import os, sys
        class Probe:
            def find_spec(self, name, path=None, target=None):
                if name == "torch" and "seen" not in globals():
                    globals()["seen"] = os.environ.get("OMP_WAIT_POLICY")
                return None
        sys.meta_path.insert(0, Probe())
        os.environ.pop("OMP_WAIT_POLICY", None)
        from prefmoe.cli.main import main
        assert "torch" not in sys.modules
        main(["policy", "eval", "/nonexistent-run"])
        print(seen)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "PASSIVE"


def test_threads_below_one_are_a_one_line_error() -> None:
    with pytest.raises(PrefMoEError, match="--threads must be at least 1, got 0"):
        set_threads(0)
