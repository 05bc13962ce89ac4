"""Configuration of an OpenVLA-style policy: a causal LM reading [BOS, image patches, prompt]
and emitting one discrete token per action dimension (LeRobot-style configuration_/modeling_ split)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

CONFIG_NAME = "goalbank_openvla.json"
# OpenVLA's prompt (openvla/openvla README; experiments/robot/openvla_utils.py)
OPENVLA_PROMPT = "In: What action should the robot take to {instruction}?\nOut:"


@dataclass(frozen=True)
class OpenVLAStyleConfig:
    """What, besides the language model's own config, fixes the policy's behaviour."""

    type: str = "openvla-style"
    image_keys: tuple[str, ...] = ("observation.image",)
    image_size: int = 224  # images are resized to this square before patching
    patch_size: int = 14
    action_dim: int = 7  # tokens per step (OpenVLA: 7)
    n_bins: int = 256  # ActionTokenizer: bins on [-1, 1]; tokens are the last n_bins vocab ids
    vocab_size: int | None = None  # the action tokenizer's vocab end (None: the LM's vocab_size)
    prompt_template: str = OPENVLA_PROMPT
    lowercase_instruction: bool = True  # OpenVLA lower-cases the instruction
    prompt_suffix_ids: tuple[int, ...] = ()  # OpenVLA-7B appends token 29871 ("▁") to the prompt
    # q01/q99 un-normalisation of [-1, 1] actions into the env's units (per dimension)
    action_low: tuple[float, ...] = field(default_factory=tuple)
    action_high: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if "{instruction}" not in self.prompt_template:
            raise ValueError("prompt_template must contain {instruction}")
        for name in ("action_low", "action_high"):
            if getattr(self, name) and len(getattr(self, name)) != self.action_dim:
                raise ValueError(f"{name} needs {self.action_dim} values")

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OpenVLAStyleConfig:
        d = dict(d)
        for k in ("image_keys", "prompt_suffix_ids", "action_low", "action_high"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def save(self, directory: Path) -> None:
        (Path(directory) / CONFIG_NAME).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, directory: Path) -> OpenVLAStyleConfig:
        return cls.from_dict(json.loads((Path(directory) / CONFIG_NAME).read_text()))
