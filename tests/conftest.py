import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
REFERENCE = MODELS / "paper_sled.toml"


@pytest.fixture
def raw_reference() -> dict:
    """The reference scenario as a raw TOML dict (to modify in tests)."""
    return tomllib.loads(REFERENCE.read_text())


def parse_raw(raw: dict):
    from rocketsled_mb import scenario
    return scenario.parse(raw, source=str(REFERENCE))
