"""TTP's model: encoders, understanding expert, action/tactile experts, MPG, sampler and policy.

``transformers`` (the InternVL adapter) is imported lazily by :mod:`ttp_rl.modules.internvl`.
"""

from ttp_rl.modules.config import CONFIGS, TTPConfig, get_config
from ttp_rl.modules.fake import make_fake_batch
from ttp_rl.modules.model import Observation, TTPModel
from ttp_rl.modules.mpg import ManifoldPreservingGate
from ttp_rl.modules.policy import TTPPolicy, build_model, make_ttp_policy
from ttp_rl.modules.sampler import FlowSampler, euler_integrate
from ttp_rl.modules.tokenizer import InstructionTokenizer, tokenize_instructions

__all__ = [
    "CONFIGS", "TTPConfig", "get_config", "make_fake_batch", "Observation", "TTPModel",
    "ManifoldPreservingGate", "TTPPolicy", "build_model", "make_ttp_policy", "FlowSampler",
    "euler_integrate", "InstructionTokenizer", "tokenize_instructions",
]
