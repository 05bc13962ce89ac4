"""Parameter-efficient baselines on the frozen policy (the paper's PEFT table): LoRA and VeRA
through the `peft` library, and BitFit (train the bias terms only).

`peft` has no BitFit tuner; BitFit is defined as "train every bias, nothing else", which needs
no adapter layers, so it selects the policy's own bias parameters. LoRA targets every Linear
and Conv2d of the policy, VeRA every Linear (peft's VeRA supports only those); recurrent layers
are left frozen because peft does not adapt them. The goal stays fixed at the prompt's.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from goalbank.errors import GoalbankError
from goalbank.protocol import PolicyAdapter
from goalbank.trainables import PolicyWeightsTrainable

PEFT_METHODS: tuple[str, ...] = ("lora", "bitfit", "vera")


def _targets(module: torch.nn.Module, kinds: tuple[type, ...]) -> list[str]:
    return [name for name, m in module.named_modules() if name and isinstance(m, kinds)]


def _bias_params(module: torch.nn.Module) -> list[torch.nn.Parameter]:
    return [p for name, p in module.named_parameters() if name.rsplit(".", 1)[-1].startswith("bias")]


def _adapter_config(method: str, targets: list[str], rank: int):
    from peft import LoraConfig, VeraConfig

    if method == "lora":
        return LoraConfig(r=rank, lora_alpha=rank, lora_dropout=0.0, target_modules=targets)
    return VeraConfig(r=rank, vera_dropout=0.0, target_modules=targets)


def inject(adapter: PolicyAdapter, method: str, rank: int = 8, seed: int = 0) -> list[torch.nn.Parameter]:
    """Add `method`'s trainable parameters to the adapter's modules, in place; return them.

    LoRA and VeRA start as the identity (peft zero-initialises B / the lambda_b scales), so the
    injected policy acts exactly as before until it is trained. LoRA's random A matrices come
    from `seed`, not from whatever the process drew before, so a run is repeatable; the modules
    are left in eval mode, as the frozen policy was (peft's layers start in train mode)."""
    if method not in PEFT_METHODS:
        raise GoalbankError(f"unknown PEFT method {method!r}", hint=f"one of: {', '.join(PEFT_METHODS)}")
    params: list[torch.nn.Parameter] = []
    for module in adapter.modules():
        if method == "bitfit":
            params += _bias_params(module)
            continue
        kinds = (torch.nn.Linear, torch.nn.Conv2d) if method == "lora" else (torch.nn.Linear,)
        targets = _targets(module, kinds)
        if targets:
            from peft import get_peft_model

            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                get_peft_model(module, _adapter_config(method, targets, rank))  # modifies `module` in place
            module.eval()
            marker = "lora_" if method == "lora" else "vera_lambda"
            params += [p for name, p in module.named_parameters() if marker in name]
    if not params:
        raise GoalbankError(f"{method}: the policy has no layer it can adapt", hint="try full fine-tuning")
    for p in params:
        p.requires_grad_(True)
    adapter.forget_fingerprint()
    return params


def peft_trainable_factory(params: list[torch.nn.Parameter]) -> Callable[[PolicyAdapter, torch.Tensor], PolicyWeightsTrainable]:
    """For `finetune_stage`: train only the injected parameters, with the goal fixed."""
    return lambda adapter, goal: PolicyWeightsTrainable(adapter, goal, params=params)


__all__ = ["PEFT_METHODS", "inject", "peft_trainable_factory"]
