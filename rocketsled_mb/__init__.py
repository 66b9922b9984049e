"""rocketsled_mb: rigid-flexible multibody simulation of rocket-propelled sleds on MuJoCo.

Public API (see README): load a scenario, simulate it, write its outputs.
"""
__version__ = "0.1.0"

from rocketsled_mb.api import load, run, run_and_write, write_model, write_track  # noqa: E402
from rocketsled_mb.errors import InputError, SimulationError  # noqa: E402

__all__ = ["load", "run", "run_and_write", "write_model", "write_track", "InputError", "SimulationError",
           "__version__"]
