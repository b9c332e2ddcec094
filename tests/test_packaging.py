"""qpwbc as a user installs it: without placo, and from a wheel outside the source tree.

Both run in subprocesses: one with an import hook that makes ``import placo`` fail, one with
``python -S`` and a ``PYTHONPATH`` that holds the installed wheel and the dependencies but
neither the source tree nor the editable install's import hook.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}

WITHOUT_PLACO = textwrap.dedent("""
    import importlib.abc, sys

    class NoPlaco(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "placo" or name.startswith("placo."):
                raise ImportError("placo is not installed (blocked by the test)")
            return None

    sys.meta_path.insert(0, NoPlaco())
    import qpwbc, qpwbc.analytic, qpwbc.backends, qpwbc.cascade, qpwbc.cli, qpwbc.compare, qpwbc.peers
    import qpwbc.plots, qpwbc.profiling, qpwbc.sim, qpwbc.spec, qpwbc.stats
    from qpwbc.cli import main
    for argv in (["validate", "free_space_reach", "constraints/model_limits.yaml"], ["info", "sample_humanoid"],
                 ["run", "--duration", "0.01", "--quiet"], ["compare", "tight_torque_reach", "--duration", "0.01", "--quiet"],
                 ["profile", "bench_talos", "--states", "2", "--solvers", "daqp", "--quiet"]):
        status = main(argv)
        assert status == 0, (argv, status)
    try:
        import placo
    except ImportError:
        pass
    else:
        raise AssertionError("the hook did not block placo")
    assert not [name for name in sys.modules if name.split(".")[0] == "placo"]
    print("ok without placo")
""")


def test_import_qpwbc_and_every_command_without_placo():
    proc = subprocess.run([sys.executable, "-c", WITHOUT_PLACO], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("ok without placo")


@pytest.fixture(scope="module")
def installed_wheel(tmp_path_factory):
    """``pip wheel . --no-deps`` (its own build folder), installed with ``pip install --no-deps --target``."""
    work = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(work),
                            f"--config-settings=build-dir={work / 'build'}"], env=ENV, capture_output=True, text=True,
                           timeout=900)
    assert build.returncode == 0, build.stderr
    (wheel,) = work.glob("qpwbc-*.whl")
    target = work / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                              str(wheel)], env=ENV, capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr
    return target


def run_installed(target: Path, cwd: Path, *args):
    """``python -S`` with the wheel first on the path, then this interpreter's own folders but the source tree
    (site-packages and the cmeel prefix, for the dependencies; without ``-S`` the editable install's import
    hook would bring the source tree back)."""
    folders = [p for p in sys.path if p and Path(p).is_dir() and Path(p).resolve() != ROOT]
    env = {**ENV, "PYTHONPATH": os.pathsep.join([str(target), *folders])}
    return subprocess.run([sys.executable, "-S", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_the_wheel_runs_its_builtin_scenarios_outside_the_source_tree(installed_wheel, tmp_path):
    where = run_installed(installed_wheel, tmp_path, "-c",
                          "import os, sys, qpwbc, qpwbc._core, qpwbc.spec as s; "
                          "print(qpwbc.__file__, qpwbc._core.__file__, s.data_dir('tasks'), s.DEFAULT_SCENARIO); "
                          f"assert list(qpwbc.__path__) == [{str(installed_wheel / 'qpwbc')!r}], qpwbc.__path__; "
                          f"assert {str(ROOT)!r} not in map(os.path.abspath, filter(None, sys.path)), sys.path")
    assert where.returncode == 0, where.stderr
    package, core, tasks, default = where.stdout.split()
    for path in (package, core, tasks, default):
        assert Path(path).is_relative_to(installed_wheel), path
    assert Path(tasks) == installed_wheel / "qpwbc" / "data" / "tasks"

    validate = run_installed(installed_wheel, tmp_path, "-m", "qpwbc.cli", "validate", "free_space_reach",
                             "tight_torque_reach", str(installed_wheel / "qpwbc" / "data" / "constraints" / "model_limits.yaml"))
    assert validate.returncode == 0, validate.stderr
    lines = validate.stdout.splitlines()
    assert lines[0] == "free_space_reach: ok (talos, 2 levels: reach / posture; 0 constraints)"
    assert lines[1].startswith("tight_torque_reach: ok (talos, 2 levels") and lines[1].endswith("2 constraints)")

    out = tmp_path / "run.json"
    run = run_installed(installed_wheel, tmp_path, "-m", "qpwbc.cli", "run", "--duration", "0.02", "--quiet",
                        "--json", str(out))
    assert run.returncode == 0, run.stderr
    summary = json.loads(out.read_text())
    assert summary["steps"] == 10 and Path(summary["scenario"]) == Path(default)
    tight = run_installed(installed_wheel, tmp_path, "-m", "qpwbc.cli", "run", "tight_torque_reach", "--duration",
                          "0.02", "--quiet")
    assert tight.returncode == 0, tight.stderr
    assert "torque_limits" in tight.stdout     # its constraint file was found next to it, inside the package


def test_pinocchio_libraries_are_pinned_to_what_it_links():
    """pin 3.8.0's libraries need liburdfdom 4.0 and libtinyxml2 10 (a fresh resolve of ``pin`` alone
    takes newer ones and ``import pinocchio`` fails): qpwbc's own requirements pin exactly the
    versions this environment loads, whose libraries carry the sonames pinocchio needs."""
    from importlib import metadata

    requires = {r.split(";")[0].replace(" ", "") for r in metadata.requires("qpwbc")}
    prefix = Path(metadata.distribution("cmeel-urdfdom").locate_file("cmeel.prefix/lib"))
    for package, soname in (("cmeel-urdfdom", "liburdfdom_sensor.so.4.0"), ("cmeel-tinyxml2", "libtinyxml2.so.10")):
        assert f"{package}=={metadata.version(package)}" in requires, package
        assert (prefix / soname).exists(), soname
