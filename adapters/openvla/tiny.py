"""A tiny OpenVLA-shaped checkpoint with random weights (tests, CI): a small `LlamaForCausalLM`
whose last 256 vocabulary ids are action tokens, a word-level tokenizer with offsets, and a patch
projector, written in the folder layout `load_model` reads."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from goalbank.adapters.openvla.configuration_openvla import OPENVLA_PROMPT, OpenVLAStyleConfig
from goalbank.adapters.openvla.modeling_openvla import OpenVLAStyle

TEXTS = (
    "push the T-shaped block onto the T target",
    "open the middle drawer of the cabinet",
    "put the bowl on the stove",
    "turn on the stove",
)


@dataclass(frozen=True)
class TinyOpenVLAConfig:
    hidden: int = 32
    layers: int = 2
    heads: int = 2
    image_size: int = 32
    patch_size: int = 8
    action_dim: int = 7
    n_bins: int = 256
    seed: int = 0


def write_tiny_openvla(path: Path, cfg: TinyOpenVLAConfig | None = None, **policy: object) -> Path:
    """Write the checkpoint folder; `policy` overrides OpenVLAStyleConfig fields (e.g. action_low)."""
    from safetensors.torch import save_file
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers
    from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast

    cfg = cfg or TinyOpenVLAConfig()
    path = Path(path)
    pre = pre_tokenizers.Whitespace()
    texts = [OPENVLA_PROMPT.replace("{instruction}", t.lower()) for t in TEXTS]
    words = sorted({w for t in texts for w, _ in pre.pre_tokenize_str(t.lower())})
    specials = ["<pad>", "<unk>", "<s>", "</s>"]
    actions = [f"<act_{i}>" for i in range(cfg.n_bins)]  # OpenVLA: the last 256 ids are actions
    vocab = {t: i for i, t in enumerate([*specials, *words, *actions])}
    backend = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    backend.normalizer = normalizers.Lowercase()
    backend.pre_tokenizer = pre
    from tokenizers.processors import TemplateProcessing

    backend.post_processor = TemplateProcessing(single="<s> $A", special_tokens=[("<s>", vocab["<s>"])])
    tok = PreTrainedTokenizerFast(
        tokenizer_object=backend, pad_token="<pad>", unk_token="<unk>", bos_token="<s>", eos_token="</s>"
    )
    torch.manual_seed(cfg.seed)
    lm = LlamaForCausalLM(
        LlamaConfig(
            vocab_size=len(vocab),
            hidden_size=cfg.hidden,
            intermediate_size=2 * cfg.hidden,
            num_hidden_layers=cfg.layers,
            num_attention_heads=cfg.heads,
            num_key_value_heads=cfg.heads,
            max_position_embeddings=256,
            pad_token_id=vocab["<pad>"],
            bos_token_id=vocab["<s>"],
            eos_token_id=vocab["</s>"],
        )
    )
    pcfg = OpenVLAStyleConfig(
        image_size=cfg.image_size,
        patch_size=cfg.patch_size,
        action_dim=cfg.action_dim,
        n_bins=cfg.n_bins,
        **policy,
    )
    model = OpenVLAStyle(pcfg, lm)
    path.mkdir(parents=True, exist_ok=True)
    lm.save_pretrained(path / "language_model")
    tok.save_pretrained(path / "language_model")
    save_file(
        {k: v.contiguous() for k, v in model.projector.state_dict().items()},
        str(path / "projector.safetensors"),
    )
    pcfg.save(path)
    return path
