"""The profile-guided build's pieces (`make install`): the CMake option's checks, and the training
workload it profiles."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CMAKE = shutil.which("cmake")


def configure(tmp_path: Path, *defines: str) -> tuple[int, str]:
    """``cmake`` configuring the core in a scratch build folder (it stops at the PGO checks or later):
    its exit status and its messages, lines joined (CMake wraps them)."""
    result = subprocess.run([CMAKE, "-S", str(ROOT), "-B", str(tmp_path / "build"), *defines],
                            capture_output=True, text=True, timeout=300)
    return result.returncode, " ".join(result.stderr.split())


@pytest.mark.skipif(CMAKE is None, reason="needs cmake on the PATH (the build's own requirement)")
def test_an_unknown_pgo_mode_is_refused(tmp_path):
    status, messages = configure(tmp_path, "-DQPWBC_PGO=sometimes")
    assert status != 0
    assert "QPWBC_PGO: expected generate, use or empty, got 'sometimes'" in messages


@pytest.mark.skipif(CMAKE is None, reason="needs cmake on the PATH (the build's own requirement)")
def test_using_a_profile_that_was_never_taken_is_refused(tmp_path):
    missing = tmp_path / "no-profile"
    status, messages = configure(tmp_path, "-DQPWBC_PGO=use", f"-DQPWBC_PGO_DIR={missing}")
    assert status != 0
    assert f"QPWBC_PGO=use: no profile in {missing}" in messages


def test_the_training_workload_runs_and_leaves_the_benchmark_out():
    """A few steps of examples/pgo_training.py on every shipped scenario but bench_talos."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    result = subprocess.run([sys.executable, str(ROOT / "examples" / "pgo_training.py"), "--steps", "3", "--hard", "1"],
                            capture_output=True, text=True, timeout=600, env=env)
    assert result.returncode == 0, result.stderr
    from qpwbc.spec import builtin_names

    profiled, left_out = result.stdout.strip().removeprefix("profiled ").split("; left out ")
    assert left_out == "bench_talos"
    assert sorted(profiled.split(", ")) == sorted(set(builtin_names("tasks")) - {"bench_talos"})
