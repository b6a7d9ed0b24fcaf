"""Shared test set-up.

float64 is switched on for the whole session (before any array is made) so
that tests can ask for it; tests of the float32 default pass float32 arrays.
Hypothesis runs a bounded number of examples with no deadline: the first call
of a jitted function compiles, which is not slowness of the code under test.
"""

import importlib.util
import os
import sys
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)

from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "project",
    max_examples=int(os.environ.get("HYPOTHESIS_MAX_EXAMPLES", "40")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("project")


@pytest.fixture
def load_experiment():
    """A function loading ``experiments/NAME.py`` as a module (the folder on ``sys.path``: the scripts import
    their `common`)."""
    folder = Path(__file__).resolve().parents[1] / "experiments"
    sys.path.insert(0, str(folder))

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
