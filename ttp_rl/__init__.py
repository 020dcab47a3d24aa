"""ttp_rl: TTP (human-centric transferable tactile pre-training) as a TorchRL extension.

Importing ``ttp_rl`` is cheap: simulators, renderers and ``transformers`` are imported lazily by
the sub-packages that need them.
"""

from ttp_rl import keys

__version__ = "0.1.0"
__all__ = ["keys", "__version__"]
