"""Shared test configuration."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

# CI runs on 2 cores; keep property tests bounded and free of wall-clock deadlines. CI is the
# gate a change must pass, so it draws the same examples every run (derandomize): only a change
# of code can turn it red. Development runs draw new examples each time and keep exploring
# (a failure they find prints the example to pin with @example).
settings.register_profile(
    "ci",
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.register_profile("dev", max_examples=100, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
