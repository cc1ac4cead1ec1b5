"""Shared fixtures: the optional real-model corpus beside the repository, and small meshes built in code."""

from __future__ import annotations

from pathlib import Path

import pytest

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
