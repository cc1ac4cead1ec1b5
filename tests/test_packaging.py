"""The built wheel carries every data file the package reads at run time, and setuptools builds it without
warning about package data it would drop or configuration it will stop accepting."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile

import pytest
from conftest import REPO_ROOT

#: What the wheel is built from (a copy, so that the build leaves nothing in the checkout).
_SOURCES = ("pyproject.toml", "README.md", "generator", "cad_templates")


def _data_files() -> list[str]:
    """The paths, inside the installed package, of every non-Python file the package ships."""
    wanted = ["interlock/py.typed"]
    wanted += [f"interlock/resources/{p.name}" for p in sorted((REPO_ROOT / "generator/resources").glob("*.json"))]
    wanted += [f"interlock/resources/assets/{p.name}" for p in sorted((REPO_ROOT / "generator/resources/assets").iterdir())]
    wanted += [f"interlock/cad_templates/{p.name}" for p in sorted((REPO_ROOT / "cad_templates").glob("*.in"))]
    return wanted


@pytest.mark.slow
def test_wheel_holds_every_data_file_without_a_packaging_warning(tmp_path):
    source = tmp_path / "source"
    source.mkdir()
    for name in _SOURCES:
        path = REPO_ROOT / name
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(path, source / name)
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(source), "--no-deps", "-v", "-w", str(tmp_path / "dist")],
        capture_output=True, text=True, timeout=600,
    )
    log = built.stdout + built.stderr
    if built.returncode != 0 and "No matching distribution found for setuptools" in log:
        pytest.skip("pip could not fetch setuptools for the isolated build (no package registry)")
    assert built.returncode == 0, log[-2000:]
    assert "Package would be ignored" not in log, "a data folder is not listed in [tool.setuptools] packages"
    # setuptools announces what it will stop building (the license as a table did so, with a date): fix it now.
    deprecated = [line.strip() for line in log.splitlines() if "BuildBackendWarning" in line and "Editable" not in line]
    assert not deprecated, f"setuptools warns about the configuration: {deprecated[0]}"
    (wheel,) = (tmp_path / "dist").glob("interlock-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [name for name in _data_files() if name not in names]
    assert not missing, f"the wheel lacks {missing}"
    assert len(_data_files()) >= 8  # py.typed, the schema, five viewer assets, two CAD templates
