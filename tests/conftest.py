"""Shared test configuration: deterministic, headless, and patient with a loaded 2-core machine."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")

from hypothesis import HealthCheck, settings  # noqa: E402

# Property tests run on shared CPUs: no per-example deadline, a modest example count.
settings.register_profile(
    "ttp_rl",
    deadline=None,
    max_examples=50,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ttp_rl"))
