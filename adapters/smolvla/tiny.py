"""A tiny SmolVLA with random weights, written to disk like a real checkpoint (tests, CI).

Nothing comes from the hub: a SmolVLM-shaped VLM config, a word-level tokenizer carrying
SmolVLM's special tokens, and its image/video processors are generated locally with
transformers' own classes; the policy is LeRobot's real `SmolVLAPolicy` built from that VLM
config and saved with `save_pretrained`, next to its pre/post-processors. The result loads
through the same `load_adapter(checkpoint=...)` path as a downloaded checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

SMOLVLM_SPECIALS = (
    "<pad>",
    "<unk>",
    "<fake_token_around_image>",
    "<global-img>",
    "<image>",
    "<end_of_utterance>",
    "<video>",
)
DEFAULT_TEXTS = (
    "push the T-shaped block onto the T target",
    "open the middle drawer of the cabinet",
    "put the bowl on the stove",
    "put the wine bottle on top of the cabinet",
    "turn on the stove",
)


@dataclass(frozen=True)
class TinySmolVLAConfig:
    """Sizes of the tiny model; the weights are a function of `seed`."""

    hidden: int = 64
    layers: int = 2
    heads: int = 4
    kv_heads: int = 2
    head_dim: int = 16
    image_size: int = 64  # the VLM's vision tower input (SmolVLA resizes with padding to this)
    patch: int = 16
    env_image: tuple[int, int] = (96, 96)  # gym-pusht's rendered observation
    state_dim: int = 2
    action_dim: int = 2
    chunk_size: int = 8
    n_action_steps: int = 4
    seed: int = 0
    texts: tuple[str, ...] = DEFAULT_TEXTS
    # PushT-like normalisation stats: actions and agent positions live in [0, 512]
    stats_mean: float = 256.0
    stats_std: float = 100.0


def write_tiny_vlm(path: Path, cfg: TinySmolVLAConfig) -> Path:
    """VLM config + tokenizer + processors in `path` (what `vlm_model_name` points at)."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import LlamaConfig, PreTrainedTokenizerFast
    from transformers.models.smolvlm import SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor
    from transformers.models.smolvlm.configuration_smolvlm import SmolVLMVisionConfig
    from transformers.models.smolvlm.video_processing_smolvlm import SmolVLMVideoProcessor

    pre = pre_tokenizers.Whitespace()
    words = sorted({w for t in cfg.texts for w, _ in pre.pre_tokenize_str(t)})
    vocab = {t: i for i, t in enumerate([*SMOLVLM_SPECIALS, *words])}
    backend = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend,
        pad_token="<pad>",
        unk_token="<unk>",
        extra_special_tokens={
            "fake_image_token": "<fake_token_around_image>",
            "global_image_token": "<global-img>",
            "image_token": "<image>",
            "end_of_utterance_token": "<end_of_utterance>",
        },
    )
    size = {"longest_edge": cfg.image_size}
    processor = SmolVLMProcessor(
        image_processor=SmolVLMImageProcessor(do_image_splitting=False, max_image_size=size, size=size),
        tokenizer=tokenizer,
        video_processor=SmolVLMVideoProcessor(),
        image_seq_len=(cfg.image_size // cfg.patch) ** 2 // 4,
    )
    processor.save_pretrained(path)
    text = LlamaConfig(
        vocab_size=len(vocab),
        hidden_size=cfg.hidden,
        intermediate_size=2 * cfg.hidden,
        num_hidden_layers=cfg.layers,
        num_attention_heads=cfg.heads,
        num_key_value_heads=cfg.kv_heads,
        head_dim=cfg.head_dim,
        pad_token_id=vocab["<pad>"],
        max_position_embeddings=256,
    )
    vision = SmolVLMVisionConfig(
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=1,
        num_attention_heads=2,
        image_size=cfg.image_size,
        patch_size=cfg.patch,
    )
    SmolVLMConfig(
        text_config=text.to_dict(),
        vision_config=vision.to_dict(),
        scale_factor=2,
        image_token_id=vocab["<image>"],
        pad_token_id=vocab["<pad>"],
    ).save_pretrained(path)
    return path


def write_tiny_smolvla(root: Path, cfg: TinySmolVLAConfig | None = None) -> Path:
    """root/vlm (VLM files) and root/policy (the checkpoint folder to pass as `checkpoint`)."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    cfg = cfg or TinySmolVLAConfig()
    root = Path(root)
    vlm = write_tiny_vlm(root / "vlm", cfg)
    h, w = cfg.env_image
    policy_cfg = SmolVLAConfig(
        vlm_model_name=str(vlm),
        load_vlm_weights=False,
        resize_imgs_with_padding=(cfg.image_size, cfg.image_size),
        num_vlm_layers=cfg.layers,
        chunk_size=cfg.chunk_size,
        n_action_steps=cfg.n_action_steps,
        max_state_dim=max(8, cfg.state_dim),
        max_action_dim=max(8, cfg.action_dim),
        num_steps=2,  # Euler steps at inference: few, for CPU speed
        input_features={
            "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w)),
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(cfg.state_dim,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(cfg.action_dim,))},
        device="cpu",
        push_to_hub=False,
    )
    torch.manual_seed(cfg.seed)
    policy = SmolVLAPolicy(policy_cfg)
    stats = {
        key: {"mean": torch.full((dim,), cfg.stats_mean), "std": torch.full((dim,), cfg.stats_std)}
        for key, dim in (("observation.state", cfg.state_dim), ("action", cfg.action_dim))
    }
    pre, post = make_pre_post_processors(policy_cfg, dataset_stats=stats)
    out = root / "policy"
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out
