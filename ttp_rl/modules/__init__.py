"""TTP's model as composable components: encoders, understanding expert, action and tactile
experts, MPG gate (:mod:`ttp_rl.modules.components`), the sampler and the policy.

``transformers`` (the InternVL adapter) is imported lazily by :mod:`ttp_rl.modules.internvl`.
"""

from ttp_rl.modules.components import COMPONENT_NAMES, ENCODER_NAMES, build_components
from ttp_rl.modules.config import CONFIGS, TTPConfig, get_config
from ttp_rl.modules.experts import ActionExpert, TactileExpert
from ttp_rl.modules.fake import make_fake_batch
from ttp_rl.modules.mot import MixtureOfTransformers, QueryContext
from ttp_rl.modules.mpg import ManifoldPreservingGate
from ttp_rl.modules.policy import TTPPolicy, make_ttp_policy
from ttp_rl.modules.sampler import FlowSampler, euler_integrate
from ttp_rl.modules.tokenizer import InstructionTokenizer, tokenize_instructions

__all__ = [
    "COMPONENT_NAMES", "ENCODER_NAMES", "build_components", "CONFIGS", "TTPConfig", "get_config",
    "ActionExpert", "TactileExpert", "make_fake_batch", "MixtureOfTransformers", "QueryContext",
    "ManifoldPreservingGate", "TTPPolicy", "make_ttp_policy", "FlowSampler", "euler_integrate",
    "InstructionTokenizer", "tokenize_instructions",
]
