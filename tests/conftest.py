"""Shared fixtures: paths to bundled and public data, skipping cleanly when absent."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CALIB_DATA = ROOT / "calib_data"
SHARED_DATA = ROOT.parent / "shared" / "data"


def require(path: Path) -> Path:
    """Skip the test when ``path`` does not exist (e.g. ../shared is absent in a user's clone)."""
    if not path.exists():
        pytest.skip(f"needs {path}")
    return path


@pytest.fixture(scope="session")
def calib_data() -> Path:
    return require(CALIB_DATA / "scenes")
