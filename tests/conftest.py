"""Shared test set-up.

float64 is switched on for the whole session (before any array is made) so
that tests can ask for it; tests of the float32 default pass float32 arrays.
Hypothesis runs a bounded number of examples with no deadline: the first call
of a jitted function compiles, which is not slowness of the code under test.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)

from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "project",
    max_examples=int(os.environ.get("HYPOTHESIS_MAX_EXAMPLES", "40")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("project")
