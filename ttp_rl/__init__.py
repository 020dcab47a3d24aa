"""ttp_rl: TTP (human-centric transferable tactile pre-training) as a TorchRL extension.

Importing ``ttp_rl`` is cheap: simulators, renderers and ``transformers`` are imported lazily by
the sub-packages that need them.
"""

import os

# torchrl imports mujoco at import time, and mujoco picks its GL backend then: default to the
# headless EGL backend (the only one that works on machines without a display).
os.environ.setdefault("MUJOCO_GL", "egl")

from ttp_rl import keys  # noqa: E402

__version__ = "0.1.0"
__all__ = ["keys", "__version__"]
