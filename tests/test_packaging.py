"""Packaging: a regular (non-editable) build installs the envs as sb3_dtsinfer.envs and no top-level envs."""

from __future__ import annotations

import ast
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
    for config in (REPO / "zoo_configs").glob("*.yml"):
        assert f"sb3_dtsinfer/zoo_configs/{config.name}" in names, "the Zoo hyperparameters ship with the package"
    packages = [init.relative_to(REPO).as_posix() for init in (REPO / "sb3_dtsinfer").rglob("__init__.py")]
    assert len(packages) >= 6 and not [package for package in packages if package not in names], "every sub-package"
    assert "sb3_dtsinfer/pearl/pearl.py" in names and "sb3_dtsinfer/maml/maml.py" in names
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


def test_the_package_has_no_import_cycle() -> None:
    """The imports between ``sb3_dtsinfer`` modules (typing-only ones too) form no cycle."""
    root = Path(__file__).resolve().parents[1]
    files = {**{path: path.relative_to(root).with_suffix("") for path in (root / "sb3_dtsinfer").rglob("*.py")}}
    files |= {
        path: Path("sb3_dtsinfer") / path.relative_to(root).with_suffix("") for path in (root / "envs").glob("*.py")
    }
    modules = {".".join(name.parts).removesuffix(".__init__"): path for path, name in files.items()}
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        imported: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sb3_dtsinfer"):
                imported |= {f"{node.module}.{alias.name}" for alias in node.names} | {node.module}
            elif isinstance(node, ast.Import):
                imported |= {alias.name for alias in node.names if alias.name.startswith("sb3_dtsinfer")}
        parent = module if path.name == "__init__.py" else module.rpartition(".")[0]
        graph[module] = {name for name in imported if name in modules and name != module and name != parent}
    state: dict[str, int] = {}

    def visit(module: str, trail: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph[module]):
            assert state.get(target) != 1, f"import cycle: {' -> '.join([*trail, module, target])}"
            if target not in state:
                visit(target, [*trail, module])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
