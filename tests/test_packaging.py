"""Packaging: a regular (non-editable) build installs the envs as sb3_dtsinfer.envs and no top-level envs."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_wheel_maps_envs_into_the_package(tmp_path: Path) -> None:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(REPO),
        ],
        check=True,
        cwd=tmp_path,
    )
    (wheel,) = tmp_path.glob("sb3_dtsinfer-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "sb3_dtsinfer/envs/__init__.py" in names
    assert "sb3_dtsinfer/envs/wrappers.py" in names
    assert not [name for name in names if name.startswith("envs/")], "a generic top-level 'envs' must not ship"
    for config in ("dtsinfer", "pearl", "td3", "rl2"):
        assert f"sb3_dtsinfer/zoo_configs/{config}.yml" in names, "the Zoo hyperparameters ship with the package"
    assert "sb3_dtsinfer/pearl/pearl.py" in names and "sb3_dtsinfer/reproduce.py" in names
    assert not [name for name in names if name.startswith("zoo_configs/")]

    target = tmp_path / "site"
    with zipfile.ZipFile(wheel) as archive:
        archive.extractall(target)
    code = "import sb3_dtsinfer.envs as e, gymnasium as g; print(e.__file__); g.make('MultiTaskPointNav-v0')"
    out = subprocess.run(
        [sys.executable, "-c", code],
        check=True,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(target)},
    )
    assert out.stdout.strip().startswith(str(target))
