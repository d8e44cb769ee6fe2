"""The package builds the ROS way (colcon, ament_python) and installs where ros2 run looks."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a colcon build and the installed executables

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ("localizer", "postprocess", "simulate")


def _tracked_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return [line for line in out.splitlines() if line and (REPO / line).is_file()]


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.fail(f"colcon not installed in the test environment ({colcon})")
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / "rail_localization"
    for rel in _tracked_files():
        dest = src / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, dest)
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    result = subprocess.run(
        [
            str(colcon),
            "--log-base",
            str(ws / "log"),
            "build",
            "--packages-select",
            "rail_localization",
            "--base-paths",
            str(ws / "src"),
            "--build-base",
            str(ws / "build"),
            "--install-base",
            str(ws / "install"),
        ],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return ws / "install" / "rail_localization"


def test_executables_installed_where_ros2_run_looks(colcon_install: Path) -> None:
    lib = colcon_install / "lib" / "rail_localization"
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file(), f"{exe} missing; lib has {sorted(p.name for p in lib.iterdir())}"
        assert os.access(exe, os.X_OK)


def test_share_holds_config_package_xml_and_index_marker(colcon_install: Path) -> None:
    share = colcon_install / "share"
    config = share / "rail_localization" / "config"
    repo_configs = sorted(p.name for p in (REPO / "config").glob("*.yaml"))
    assert repo_configs, "the repo bundles no config/*.yaml"
    assert sorted(p.name for p in config.glob("*.yaml")) == repo_configs
    assert (share / "rail_localization" / "package.xml").is_file()
    assert (share / "ament_index" / "resource_index" / "packages" / "rail_localization").is_file()


def test_installed_executable_answers_help(colcon_install: Path) -> None:
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    for name in EXECUTABLES:
        result = subprocess.run(
            [sys.executable, str(colcon_install / "lib" / "rail_localization" / name), "--help"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 0, f"{name}: {result.stderr}"
        assert "usage" in result.stdout.lower()
