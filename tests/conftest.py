"""Shared fixtures: the read-only public data beside the project, skipped cleanly when absent."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("CHIMERA_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Callable[..., Path]:
    """``shared_data("se-sync", "intel.g2o")``: a path in ../shared/data, or skip when absent."""

    def get(*parts: str) -> Path:
        p = SHARED_DATA.joinpath(*parts)
        if not p.exists():
            pytest.skip(f"shared data not available: {p}")
        return p

    return get


@pytest.fixture(scope="session")
def euroc_micro(shared_data: Callable[..., Path]) -> Path:
    return shared_data("euroc_v101_micro")


@pytest.fixture(scope="session")
def synthetic_room(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Path]:
    """``synthetic_room(duration=2.0, seed=11, scale=0.25)``: a synthetic room dataset, made once
    per session for each (duration, seed, scale) and shared by the tests that read it."""
    made: dict[tuple[float, int, float], Path] = {}

    def get(*, duration: float, seed: int, scale: float) -> Path:
        key = (duration, seed, scale)
        if key not in made:
            from chimera.datasets import generate  # only the tests that need one pay for it

            path = tmp_path_factory.mktemp("room") / "room"
            made[key] = generate(path, scene="room", duration=duration, seed=seed, scale=scale).path
        return made[key]

    return get
