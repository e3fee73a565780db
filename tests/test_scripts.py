"""scripts/_venv.sh installs only when the venv is missing or what it was installed from changed."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture
def project(tmp_path: pathlib.Path) -> pathlib.Path:
    """A project folder with a pyproject.toml and a .venv whose python only logs what it is asked to run."""
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "demo"\ndependencies = ["numpy"]\n')
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "_venv.sh", tmp_path / "scripts" / "_venv.sh")
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    python = bin_dir / "python"
    python.write_text(f'#!/bin/sh\necho "$@" >> "{tmp_path}/pip.log"\n')
    python.chmod(0o755)
    return tmp_path


def ensure(project: pathlib.Path, extras: str = "") -> list[str]:
    """Run ``ensure_venv`` once; the pip commands it ran (from the fake python's log), then clear the log."""
    subprocess.run(["bash", "-c", f'. scripts/_venv.sh && ensure_venv "{project}" {extras}'], cwd=project,
                   check=True, timeout=30)
    log = project / "pip.log"
    lines = log.read_text().splitlines() if log.exists() else []
    log.unlink(missing_ok=True)
    return lines


def test_installs_once_then_not_until_pyproject_or_the_extras_change(project):
    assert ensure(project) == [f"-m pip install -q --disable-pip-version-check -e {project}"]
    assert ensure(project) == []  # ready: nothing to do
    assert ensure(project, "dev") == [f"-m pip install -q --disable-pip-version-check -e {project}[dev]"]
    assert ensure(project, "dev") == []
    assert ensure(project) == []  # the dev install serves a plain request
    pyproject = project / "pyproject.toml"
    pyproject.write_text(pyproject.read_text().replace('["numpy"]', '["numpy", "scipy"]'))  # a new dependency
    assert ensure(project, "dev") == [f"-m pip install -q --disable-pip-version-check -e {project}[dev]"]
    assert ensure(project, "dev") == []
    (project / "simulators").mkdir()
    (project / "simulators" / "loop.c").write_text("int f(void) { return 1; }\n")  # an extension the install builds
    assert len(ensure(project, "dev")) == 1
    assert ensure(project, "dev") == []
    (project / "simulators" / "loop.c").write_text("int f(void) { return 2; }\n")
    assert len(ensure(project, "dev")) == 1


def test_a_failed_install_leaves_no_stamp_and_is_tried_again(project):
    python = project / ".venv" / "bin" / "python"
    python.write_text(f'#!/bin/sh\necho "$@" >> "{project}/pip.log"\nexit 1\n')
    with pytest.raises(subprocess.CalledProcessError):
        ensure(project)
    assert not (project / ".venv" / "polsearch-install.stamp").exists()
    python.write_text(f'#!/bin/sh\necho "$@" >> "{project}/pip.log"\n')
    (project / "pip.log").unlink()
    assert len(ensure(project)) == 1


def test_scripts_polsearch_starts_within_half_a_second_of_the_venvs_own_command():
    """On this checkout's ready venv (the one running the tests): the script adds the stamp check only."""
    script, direct = ROOT / "scripts" / "polsearch", ROOT / ".venv" / "bin" / "polsearch"
    if not direct.exists() or not (ROOT / ".venv" / "polsearch-install.stamp").exists():
        pytest.skip("needs the checkout's .venv made by scripts/test.sh or scripts/polsearch")
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLSEARCH_")}

    def best_of_five(command: list[str]) -> float:
        times = []
        for _ in range(5):
            start = time.perf_counter()
            out = subprocess.run(command, capture_output=True, text=True, env=env, timeout=60)
            times.append(time.perf_counter() - start)
            assert out.returncode == 0, out.stderr
        return min(times)

    assert best_of_five([str(script), "--version"]) - best_of_five([str(direct), "--version"]) < 0.5
