"""Shared fixtures: the optional real-model corpus beside the repository, and small meshes built in code."""

from __future__ import annotations

from pathlib import Path

import pytest

from interlock.cli import main

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_MODELS = REPO_ROOT.parent / "shared" / "models"


def shared_model(name: str) -> Path:
    """Path of a model in ../shared/models, or skip the test with a clear reason when it is absent."""
    path = SHARED_MODELS / name
    if not path.is_file():
        pytest.skip(f"{path} is absent (../shared/models exists only beside the development checkout)")
    return path


def shared_models(prefix: str) -> list[Path]:
    """All models in ../shared/models whose name starts with ``prefix`` (empty when the folder is absent)."""
    if not SHARED_MODELS.is_dir():
        return []
    return sorted(p for p in SHARED_MODELS.iterdir() if p.name.startswith(prefix) and p.suffix != ".md"
                  and p.suffix != ".tsv")


@pytest.fixture
def shared_models_dir() -> Path:
    if not SHARED_MODELS.is_dir():
        pytest.skip(f"{SHARED_MODELS} is absent (it exists only beside the development checkout)")
    return SHARED_MODELS


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of one ``interlock`` command run in-process."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    """The single stderr line of a failed command (asserting that there is exactly one, no traceback)."""
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert "Traceback" not in err and err.startswith("interlock: ")
    return err.rstrip("\n")
