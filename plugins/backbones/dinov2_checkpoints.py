"""Key layouts of DINOv2 checkpoints, translated to the official one that ``VisionTransformer`` uses.

Official: ``cls_token``, ``pos_embed``, ``blocks.N.attn.qkv`` ...; training checkpoints with
block chunks name blocks ``blocks.C.N`` (N stays the global block index). HF transformers on
disk: ``embeddings.*``, ``encoder.layer.N.attention.attention.{query,key,value}`` (qkv split in
thirds), ``layer_scaleK.lambda1``, ``mlp.weights_in/weights_out`` (SwiGLU), ``layernorm``; the
names of transformers >= 5 in memory (``q_proj``, ``o_proj``, ``gate_proj``, ...) are read too.
A key no rule knows is passed through unchanged, so strict loading reports it as unexpected.
"""

from __future__ import annotations

import re

import torch
from torch import Tensor

_LAYER = r"encoder\.layer\.(\d+)\."

# HF key -> official key, one tensor each.
_HF_RENAMES: tuple[tuple[str, str], ...] = (
    (r"embeddings\.cls_token", "cls_token"),
    (r"embeddings\.mask_token", "mask_token"),
    (r"embeddings\.register_tokens", "register_tokens"),
    (r"embeddings\.position_embeddings", "pos_embed"),
    (r"embeddings\.patch_embeddings\.projection\.(weight|bias)", r"patch_embed.proj.\1"),
    (_LAYER + r"(norm1|norm2)\.(weight|bias)", r"blocks.\1.\2.\3"),
    (_LAYER + r"attention\.(?:output\.dense|o_proj)\.(weight|bias)", r"blocks.\1.attn.proj.\2"),
    (_LAYER + r"layer_scale([12])\.lambda1", r"blocks.\1.ls\2.gamma"),
    (_LAYER + r"mlp\.(fc1|fc2)\.(weight|bias)", r"blocks.\1.mlp.\2.\3"),
    (_LAYER + r"mlp\.weights_in\.(weight|bias)", r"blocks.\1.mlp.w12.\2"),
    (_LAYER + r"mlp\.(?:weights_out|down_proj)\.(weight|bias)", r"blocks.\1.mlp.w3.\2"),
    (r"layernorm\.(weight|bias)", r"norm.\1"),
)

# HF keys whose tensors are stacked along dim 0, in this part order, into one official tensor.
# Pattern groups: (layer, part, weight|bias).
_HF_MERGES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    (
        _LAYER + r"attention\.attention\.(query|key|value)\.(weight|bias)",
        ("query", "key", "value"),
        r"blocks.\1.attn.qkv.\3",
    ),
    (
        _LAYER + r"attention\.(q_proj|k_proj|v_proj)\.(weight|bias)",
        ("q_proj", "k_proj", "v_proj"),
        r"blocks.\1.attn.qkv.\3",
    ),
    (_LAYER + r"mlp\.(gate_proj|up_proj)\.(weight|bias)", ("gate_proj", "up_proj"), r"blocks.\1.mlp.w12.\3"),
)


def is_hf_layout(state: dict[str, Tensor]) -> bool:
    return "embeddings.patch_embeddings.projection.weight" in state


def is_official_layout(state: dict[str, Tensor]) -> bool:
    return "patch_embed.proj.weight" in state


def unchunk_blocks(state: dict[str, Tensor]) -> tuple[dict[str, Tensor], bool]:
    """``blocks.C.N.*`` -> ``blocks.N.*``; also says whether the checkpoint was chunked."""
    chunked = re.compile(r"^blocks\.\d+\.(\d+)\.")
    renamed = {chunked.sub(r"blocks.\1.", key): value for key, value in state.items()}
    return renamed, any(chunked.match(key) for key in state)


def hf_to_official(state: dict[str, Tensor]) -> dict[str, Tensor]:
    """Translate an HF transformers DINOv2 state dict to official key names."""
    out: dict[str, Tensor] = {}
    merges: dict[str, tuple[tuple[str, ...], dict[str, str]]] = {}  # official key -> (order, part -> HF key)
    for key, value in state.items():
        for pattern, order, target in _HF_MERGES:
            if match := re.fullmatch(pattern, key):
                merges.setdefault(match.expand(target), (order, {}))[1][match.group(2)] = key
                break
        else:
            rename = next(((p, t) for p, t in _HF_RENAMES if re.fullmatch(p, key)), None)
            out[re.sub(*rename, key) if rename else key] = value
    for target, (order, parts) in merges.items():
        if set(parts) == set(order):
            out[target] = torch.cat([state[parts[part]] for part in order], dim=0)
        else:  # incomplete: keep the HF names so the report names them and the missing target
            out.update({key: state[key] for key in parts.values()})
    return out
