"""Understanding expert backed by a local Hugging Face InternVL-3.5 checkpoint (optional extra).

Needs ``transformers`` (``pip install ttp_rl[vlm]``), imported lazily. The checkpoint must be in the
Hugging Face ``InternVLModel`` format (e.g. a local copy of an ``InternVL3_5-*-HF`` repository);
nothing is downloaded (``local_files_only=True``).

How the query is run (the paper's understanding expert, as in Being-H0.5):

- images uint8 ``[B, V, 3, H, W]`` are resized (bilinear, antialiased) to the vision tower's input
  size and normalised with ImageNet statistics (InternVL's preprocessing), encoded by the vision
  tower, pixel-shuffled and projected by InternVL's own ``get_image_features``;
- the instruction tokens are embedded with the language model's input embeddings; they are the
  checkpoint's own tokenizer's ids (the policy tokenizes with
  :class:`~ttp_rl.modules.checkpoint_tokenizer.CheckpointTokenizer`; the built-in byte-level ids
  would be valid indices without the pretrained meaning);
- the state and tactile-history tokens (from the policy's encoders, in the language model's width)
  are appended, and the language model runs once with its KV cache on. The per-layer keys/values
  (after its RoPE and QK-norm) are what the action and tactile experts attend to.

Differences from the built-in backbone: the language model is causal within the query (as in
Being-H0.5); the answer tokens' queries and keys are made the way the cached keys were: RMS-
normalised per head (Qwen3's QK-norm, here without a learned gain) and rotated with the language
model's own RoPE at the positions after the query (:meth:`InternVLUnderstanding.answer_rotary`,
applied by :class:`~ttp_rl.modules.transformer.JointAttention`), so an answer query meets the
rotated context keys at their relative offsets, as one packed sequence would. The packed schedule
is not available, so ``use_cache=False`` re-encodes the query every step.
"""

from __future__ import annotations

import importlib.util

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["InternVLUnderstanding", "HAS_TRANSFORMERS"]

HAS_TRANSFORMERS = importlib.util.find_spec("transformers") is not None

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _require_transformers():
    if not HAS_TRANSFORMERS:
        raise ImportError(
            "the InternVL understanding expert needs `transformers`: pip install 'ttp_rl[vlm]'"
        )
    import transformers

    return transformers


def _layer_kv(cache, depth: int):
    """Per-layer ``(k, v)`` from a transformers cache (new ``.layers`` or legacy layouts)."""
    if hasattr(cache, "layers"):
        return tuple((layer.keys, layer.values) for layer in cache.layers[:depth])
    if hasattr(cache, "key_cache"):
        return tuple(zip(cache.key_cache[:depth], cache.value_cache[:depth], strict=True))
    return tuple((k, v) for k, v in cache[:depth])


class InternVLUnderstanding(nn.Module):
    """Adapter of an ``InternVLModel`` to the understanding-expert interface.

    Args:
        model: a ``transformers.InternVLModel``.

    Keyword Args:
        num_views: ``V``.

    Attributes: ``width`` (language-model hidden size), ``depth``, ``kv_heads``, ``head_dim``.
    """

    supports_packed = False

    def __init__(self, model: nn.Module, *, num_views: int = 1) -> None:
        super().__init__()
        self.model = model
        text = model.config.text_config
        vision = model.config.vision_config
        self.width = text.hidden_size
        self.depth = text.num_hidden_layers
        self.kv_heads = text.num_key_value_heads
        self.head_dim = getattr(text, "head_dim", None) or text.hidden_size // text.num_attention_heads
        size = vision.image_size
        self.vision_size = tuple(size) if isinstance(size, (list, tuple)) else (size, size)
        self.num_views = num_views
        self.feature_layer = model.config.vision_feature_layer
        self.select_strategy = model.config.vision_feature_select_strategy
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)

    @classmethod
    def from_pretrained(cls, path: str, *, num_views: int = 1, image_size: int | None = None,
                        torch_dtype: torch.dtype | None = None) -> InternVLUnderstanding:
        """Load ``InternVLModel`` from the local directory ``path`` (never downloads).

        ``image_size`` is the policy's input size; images are resized to the vision tower's size.
        """
        transformers = _require_transformers()
        kwargs = {"local_files_only": True}
        if torch_dtype is not None:
            kwargs["dtype"] = torch_dtype
        try:
            model = transformers.InternVLModel.from_pretrained(path, **kwargs)
        except OSError as err:
            raise FileNotFoundError(
                f"no InternVL checkpoint (HF format) in {path!r}: {err}") from err
        return cls(model, num_views=num_views)

    def answer_rotary(self, n: int, offset: int, *, dtype: torch.dtype,
                      device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """The language model's own rotary embedding at positions ``offset .. offset + n - 1``:
        ``(cos, sin)``, each ``[n, D]``. The query ran with the positions ``0 .. N_q - 1`` (no
        ``position_ids`` given: transformers counts every slot, padding included), so the answer
        tokens continue at ``offset = N_q``, action tokens first, as one packed sequence."""
        pos = torch.arange(offset, offset + n, device=device)[None]  # [1, n]
        probe = torch.empty(1, n, self.head_dim, device=device, dtype=dtype)
        cos, sin = self.model.language_model.rotary_emb(probe, pos)  # [1, n, D] each
        return cos[0], sin[0]

    def _pixels(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, V, 3, H, W]`` -> normalised float ``[B V, 3, S, S]``."""
        x = images.flatten(0, 1).float() / 255.0  # [B V, 3, H, W]
        if tuple(x.shape[-2:]) != self.vision_size:
            x = F.interpolate(x, size=self.vision_size, mode="bilinear", antialias=True,
                              align_corners=False)
        return (x - self.mean) / self.std

    def forward(self, images: torch.Tensor, tokens: torch.Tensor, tokens_mask: torch.Tensor,
                extra: torch.Tensor, extra_mask: torch.Tensor):
        """Run InternVL over ``[image, language, extra]`` (``extra [B, N_e, W]``: the state and
        tactile-history tokens); returns the per-layer ``(keys, values [B, depth, H_kv, N_q, D],
        mask [B, N_q])``."""
        b, v = images.shape[:2]
        feats = self.model.get_image_features(
            pixel_values=self._pixels(images), vision_feature_layer=self.feature_layer,
            vision_feature_select_strategy=self.select_strategy)
        feats = getattr(feats, "pooler_output", feats)  # [B V, n, W]
        img = feats.reshape(b, v * feats.shape[1], feats.shape[2])  # [B, V n, W]
        txt = self.model.get_input_embeddings()(tokens)  # [B, T_l, W]
        x = torch.cat([img, txt.to(img.dtype), extra.to(img.dtype)], dim=1)  # [B, N_q, W]
        img_mask = torch.ones(img.shape[:2], dtype=torch.bool, device=img.device)
        mask = torch.cat([img_mask, tokens_mask, extra_mask], dim=1)  # [B, N_q]
        out = self.model.language_model(inputs_embeds=x, attention_mask=mask.long(), use_cache=True)
        cache = out.get("cache", None)
        if cache is None:
            cache = out.get("past_key_values")
        kv = _layer_kv(cache, self.depth)
        return (torch.stack([k for k, _ in kv], 1), torch.stack([v for _, v in kv], 1),
                mask)  # [B, depth, H_kv, N_q, D]
