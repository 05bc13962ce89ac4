"""Where a policy runs: its device and compute dtype (`-O device=cuda`, `-O dtype=bfloat16`).

Every adapter accepts the two options; CPU and float32 are the default. They are placement,
not identity: the policy's fingerprint is taken from its weights as loaded, before they are
moved or cast, so a goal tuned on a GPU in bfloat16 is recognised as a goal for the same
policy on a CPU in float32. Goals stay float32 masters (what the bank stores) and are cast to
the compute dtype where they enter the network, so Adam's updates are not rounded to bfloat16.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from goalbank.errors import GoalbankError

PLACEMENT_OPTIONS = ("device", "dtype")
CPU_DEVICE = torch.device("cpu")
DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16, "float64": torch.float64}


def parse_device(value: Any) -> torch.device:
    try:
        device = torch.device(str(value))
    except (RuntimeError, ValueError) as e:
        raise GoalbankError(f"unknown device {value!r}", hint="use cpu, cuda, cuda:N or mps") from e
    if device.type == "cuda" and not torch.cuda.is_available():
        raise GoalbankError(
            f"device {value!r} was asked for, but CUDA is not available on this machine",
            hint="leave -O device unset (CPU is the default), or run on a machine with an NVIDIA GPU "
            "and a CUDA build of torch",
        )
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise GoalbankError(f"there is no {device} (this machine has {torch.cuda.device_count()} GPU(s))",
                            hint="use cuda:0 .. cuda:N-1")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise GoalbankError("device 'mps' was asked for, but MPS is not available", hint="use cpu")
    return device


def parse_dtype(value: Any) -> torch.dtype:
    if str(value) not in DTYPES:
        raise GoalbankError(f"unknown dtype {value!r}", hint=f"use one of {', '.join(DTYPES)} (float32 is the default)")
    return DTYPES[str(value)]


@dataclass(frozen=True)
class Placement:
    """The device and floating-point dtype a policy computes in."""

    device: torch.device = CPU_DEVICE
    dtype: torch.dtype = torch.float32

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> Placement:
        """From `-O` options (`device`, `dtype`; both optional), validated with a hint."""
        device = parse_device(options["device"]) if options.get("device") is not None else CPU_DEVICE
        dtype = parse_dtype(options["dtype"]) if options.get("dtype") is not None else torch.float32
        return cls(device, dtype)

    @property
    def is_default(self) -> bool:
        return self.device.type == "cpu" and self.dtype == torch.float32

    def inputs(self, x: Any) -> torch.Tensor:
        """A model input on the device; floating inputs in the compute dtype, integers as they are."""
        t = torch.as_tensor(x)
        if t.is_floating_point():
            return t.to(device=self.device, dtype=self.dtype)
        return t.to(device=self.device)

    def goal(self, goal: torch.Tensor) -> torch.Tensor:
        """The goal where it enters the network (differentiable: gradients flow to the master)."""
        return goal.to(device=self.device, dtype=self.dtype)

    def place(self, module: torch.nn.Module) -> torch.nn.Module:
        """Move and cast a module's floating parameters and buffers (integer buffers keep their dtype)."""
        return module.to(device=self.device, dtype=self.dtype)

    def autocast(self) -> Any:
        """Mixed precision for networks written for float32 (MineStudio's): weights stay float32,
        matmuls and convolutions run in the compute dtype (torch.autocast), as MineStudio itself
        trains in bf16. A no-op in float32."""
        return torch.autocast(self.device.type, dtype=self.dtype, enabled=self.dtype != torch.float32)

    def describe(self) -> str:
        return f"{self.device} {str(self.dtype).removeprefix('torch.')}"


CPU = Placement()


def split_placement(options: dict[str, Any]) -> tuple[dict[str, Any], Placement]:
    """(the family's own options, the placement) from one `-O` option table."""
    rest = {k: v for k, v in options.items() if k not in PLACEMENT_OPTIONS}
    return rest, Placement.from_options(options)


__all__ = ["CPU", "DTYPES", "PLACEMENT_OPTIONS", "Placement", "parse_device", "parse_dtype", "split_placement"]
