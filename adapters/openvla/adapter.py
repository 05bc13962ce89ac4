"""OpenVLA-style discrete-action-token VLAs behind the goalbank protocol.

The goal is a soft prompt: the token embeddings (L, D) of the instruction span inside OpenVLA's
prompt ("In: What action should the robot take to {instruction}?\\nOut:"). Every other row of
the input (BOS, image patches, the template words, the action tokens) is the frozen model's.

Log-probs are exact: the model emits one token per action dimension (7 for OpenVLA), drawn from
the last 256 vocabulary ids (OpenVLA's ActionTokenizer), so log pi(a_t | o_t, g) is the sum of
log-softmax over the full vocabulary at those positions, under teacher forcing. Acting samples
from that same full-vocabulary distribution (or takes the argmax, as OpenVLA's greedy
`generate` does), so the recorded tokens' log-probs are those of the behaviour policy.

OpenVLA-7B itself needs its modeling code from the hub (trust_remote_code) and 15 GB of weights;
this adapter speaks the Hugging Face interface that code uses (`get_input_embeddings`, a forward
over `inputs_embeds`) and loads checkpoints in the layout `tiny.py` writes.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from goalbank.adapters.openvla.configuration_openvla import CONFIG_NAME, OpenVLAStyleConfig
from goalbank.adapters.openvla.modeling_openvla import ActionTokenizer, OpenVLAStyle
from goalbank.adapters.soft_prompt import (
    check_goal_shape,
    match_row_norms,
    resolve_pretrained,
    tokenizer_digest,
)

from goalbank.errors import GoalbankError, InvalidGoalError, MissingDependencyError, NotFoundError
from goalbank.protocol import (
    ActOutput,
    PolicyAdapter,
    TrajectoryBatch,
    reports_build_options,
    sample_categorical,
)

DEFAULT_CHECKPOINT = "openvla/openvla-7b"


class OpenVLAAdapter(PolicyAdapter):
    name: ClassVar[str] = "openvla"
    stateless: ClassVar[bool] = True  # one action per observation, no memory
    likelihood: ClassVar[str] = "exact"
    # the paper's OpenVLA / LIBERO-goal recipe: Adam, lr 1e-5, beta 0.3, 10 positive + 10 negative
    tuning_defaults: ClassVar[dict[str, Any]] = {
        "beta": 0.3,
        "lr": 1e-5,
        "pairs": 10,
        "pair_mode": "success",
        "rollouts": 50,
        "epochs": 50,
        "logp_batch": 16,
        "envs": 8,
        "eval_episodes": 50,
        "val_episodes": 20,
        "preflight_episodes": 20,
    }

    def __init__(
        self,
        model: OpenVLAStyle,
        tokenizer: Any,
        *,
        prompt: str | None = None,
        row_batch: int = 64,
    ) -> None:
        self.model = model.eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.cfg = model.cfg
        self.tokenizer = tokenizer
        self.row_batch = row_batch
        vocab = self.cfg.vocab_size or int(model.get_input_embeddings().num_embeddings)
        self.actions = ActionTokenizer(vocab, self.cfg.n_bins)
        self.task_text: str | None = None
        self._ids: torch.Tensor | None = None  # prompt ids after BOS (template + instruction + suffix)
        self._bos: torch.Tensor | None = None
        self._span: tuple[int, int] = (0, 0)  # instruction span inside _ids
        if prompt is not None:
            self.set_prompt(prompt)

    # --- identity -------------------------------------------------------------------------
    @property
    def goal_shape(self) -> tuple[int, ...]:
        if self._ids is None:
            raise GoalbankError("the soft prompt's length is set by the task text", hint="pass a task spec")
        return (self._span[1] - self._span[0], int(self.model.get_input_embeddings().embedding_dim))

    def modules(self) -> Iterable[torch.nn.Module]:
        return [self.model]

    def config(self) -> dict[str, Any]:
        lm_cfg = self.model.language_model.config.to_dict()
        for k in ("_name_or_path", "transformers_version", "name_or_path"):
            lm_cfg.pop(k, None)
        return {
            "policy": self.cfg.to_dict(),
            "language_model": json.loads(json.dumps(lm_cfg, default=str)),
            "tokenizer_sha256": tokenizer_digest(self.tokenizer),
        }

    # --- prompt and goal --------------------------------------------------------------------
    def set_prompt(self, text: str) -> None:
        """Tokenize the full prompt once and locate the instruction's tokens by character offsets."""
        instruction = text.lower() if self.cfg.lowercase_instruction else text
        before, _, _ = self.cfg.prompt_template.partition("{instruction}")
        prompt = self.cfg.prompt_template.format(instruction=instruction)
        if not getattr(self.tokenizer, "is_fast", False):
            raise GoalbankError("the openvla adapter needs a fast tokenizer (character offsets)")
        enc = self.tokenizer(prompt, return_offsets_mapping=True, add_special_tokens=True)
        ids, offsets = list(enc["input_ids"]), list(enc["offset_mapping"])
        lo, hi = len(before), len(before) + len(instruction)
        inside = [i for i, (a, b) in enumerate(offsets) if b > a and a >= lo and b <= hi]
        if not inside or inside != list(range(inside[0], inside[-1] + 1)):
            raise InvalidGoalError(f"cannot find the instruction {instruction!r} as one token span")
        bos = self.tokenizer.bos_token_id
        has_bos = bos is not None and ids and ids[0] == bos
        dev = self.placement.device
        self._bos = torch.tensor(ids[:1] if has_bos else [], dtype=torch.long, device=dev)
        rest = ids[1:] if has_bos else ids
        shift = 1 if has_bos else 0
        self._ids = torch.tensor(rest + list(self.cfg.prompt_suffix_ids), dtype=torch.long, device=dev)
        self._span = (inside[0] - shift, inside[-1] + 1 - shift)
        self.task_text = text

    def initial_goal(self, prompt: dict[str, Any]) -> torch.Tensor:
        if prompt.get("kind") != "text":
            raise InvalidGoalError("the openvla adapter takes text prompts only")
        if self._ids is None:
            self.set_prompt(prompt["text"])
        elif prompt["text"] != self.task_text:
            other = OpenVLAAdapter(self.model, self.tokenizer, prompt=prompt["text"])
            other.placement = self.placement
            if other.goal_shape != self.goal_shape:
                raise InvalidGoalError(
                    f"{prompt['text']!r} spans {other.goal_shape[0]} tokens, this soft prompt {self.goal_shape[0]}",
                    hint="build one adapter per task text",
                )
            return other.initial_goal(prompt)
        s, e = self._span
        with torch.no_grad():
            return self.model.get_input_embeddings()(self._ids[s:e]).detach().float().cpu().clone()

    def on_placed(self) -> None:
        if self._ids is not None:
            self._ids, self._bos = self._ids.to(self.placement.device), self._bos.to(self.placement.device)

    def project_goal(self, goal: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """Rescale each token row to the reference row's norm (embedding rows live near fixed norms)."""
        return match_row_norms(goal, reference)

    def prefix_embeds(self, patches: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(M, P, D) patches -> (M, S, D): BOS, patches, prompt with the goal over the span."""
        check_goal_shape(goal, self.goal_shape)
        emb = self.model.get_input_embeddings()
        m = patches.shape[0]
        s, e = self._span
        text = emb(self._ids)
        text = torch.cat([text[:s], goal.to(device=text.device, dtype=text.dtype), text[e:]], dim=0)
        parts = [emb(self._bos).expand(m, -1, -1)] if self._bos.numel() else []
        parts += [patches.to(text.dtype), text.unsqueeze(0).expand(m, -1, -1)]
        return torch.cat(parts, dim=1)

    # --- acting ---------------------------------------------------------------------------
    def preprocess(self, obs: Any) -> dict[str, np.ndarray]:
        """Only the cameras the model reads, as uint8 (exact for 8-bit camera images)."""
        out = {}
        for k in self.cfg.image_keys:
            if k not in obs:
                raise GoalbankError(f"the observation has no {k!r}", hint=f"it has: {', '.join(obs)}")
            a = np.asarray(obs[k])
            out[k] = np.rint(np.clip(a, 0, 1) * 255).astype(np.uint8) if a.dtype.kind == "f" else a
        return out

    def patches(self, obs: dict[str, Any]) -> torch.Tensor:
        imgs = [self.placement.inputs(torch.as_tensor(np.asarray(obs[k])).float() / 255.0) for k in self.cfg.image_keys]
        return self.model.projector(imgs)

    def initial_state(self, batch_size: int) -> None:
        return None

    def unnormalize(self, x: np.ndarray) -> np.ndarray:
        if not self.cfg.action_low:
            return x.astype(np.float32)
        low, high = np.asarray(self.cfg.action_low), np.asarray(self.cfg.action_high)
        return (low + (x + 1.0) / 2.0 * (high - low)).astype(np.float32)

    def act(
        self,
        obs: dict[str, np.ndarray],
        state: Any,
        goal: torch.Tensor,
        generators: Sequence[torch.Generator] | None,
    ) -> ActOutput:
        """One token per action dimension, autoregressively, over the full vocabulary."""
        with torch.no_grad():
            seq = self.prefix_embeds(self.patches(obs), goal)
            emb = self.model.get_input_embeddings()
            tokens = []
            for _ in range(self.cfg.action_dim):
                logits = self.model.logits(seq, torch.ones(seq.shape[:2], dtype=torch.long, device=seq.device))[:, -1]
                tok = sample_categorical(logits.float(), generators)
                tokens.append(tok)
                seq = torch.cat([seq, emb(tok).unsqueeze(1)], dim=1)
        ids = torch.stack(tokens, dim=1).cpu().numpy().astype(np.int64)
        return ActOutput(
            actions={"tokens": ids, "action": self.unnormalize(self.actions.decode(ids))}, state=None
        )

    def env_action(self, actions: dict[str, np.ndarray], index: int) -> np.ndarray:
        return actions["action"][index]

    # --- likelihood -----------------------------------------------------------------------
    def goal_independent_features(self, batch: TrajectoryBatch) -> dict[str, Any]:
        """Image patch embeddings of every real step (the projector does not see the goal)."""
        rows, cols = torch.nonzero(batch.mask, as_tuple=True)
        obs = {k: batch.obs[k][rows, cols].cpu().numpy() for k in self.cfg.image_keys}
        patches = torch.cat(
            [
                self.patches({k: v[s : s + self.row_batch] for k, v in obs.items()})
                for s in range(0, rows.shape[0], self.row_batch)
            ]
        )
        return {"rows": rows, "cols": cols, "patches": patches, "tokens": batch.actions["tokens"][rows, cols]}

    def step_logps(self, patches: torch.Tensor, tokens: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Exact log pi(tokens | patches, goal) per step (M,): teacher forcing, summed over dims."""
        prefix = self.prefix_embeds(patches, goal)
        emb = self.model.get_input_embeddings()
        seq = torch.cat([prefix, emb(tokens.long())], dim=1)
        logits = self.model.logits(seq, torch.ones(seq.shape[:2], dtype=torch.long, device=seq.device))
        s, a = prefix.shape[1], tokens.shape[1]
        logp = torch.log_softmax(logits[:, s - 1 : s - 1 + a].float(), dim=-1)
        return logp.gather(-1, tokens.long().unsqueeze(-1)).squeeze(-1).sum(dim=-1)

    def log_probs(
        self, batch: TrajectoryBatch, goal: torch.Tensor, features: Any | None = None
    ) -> torch.Tensor:
        f = features if features is not None else self.goal_independent_features(batch)
        out = torch.zeros(batch.size, batch.horizon, dtype=torch.float32, device=self.placement.device)
        for s in range(0, f["rows"].shape[0], self.row_batch):
            sl = slice(s, s + self.row_batch)
            lp = self.step_logps(f["patches"][sl], f["tokens"][sl], goal)
            out = out.index_put((f["rows"][sl], f["cols"][sl]), lp)
        return out


def load_model(checkpoint: Path) -> tuple[OpenVLAStyle, Any]:
    """An OpenVLA-style folder: goalbank_openvla.json, language_model/ (HF causal LM +
    tokenizer), projector.safetensors."""
    from safetensors.torch import load_file
    from transformers import AutoModelForCausalLM, AutoTokenizer

    if not (checkpoint / CONFIG_NAME).is_file():
        cfg_file = checkpoint / "config.json"
        remote = cfg_file.is_file() and "auto_map" in json.loads(cfg_file.read_text())
        raise MissingDependencyError(
            f"{checkpoint} is not an OpenVLA-style goalbank checkpoint (no {CONFIG_NAME})"
            + ("; it needs modeling code from the hub (trust_remote_code)" if remote else ""),
            hint="OpenVLA-7B (openvla/openvla-7b) ships its model code on the hub and cannot be fetched "
            "or run here; export its language model with save_pretrained into DIR/language_model, its "
            f"projector as DIR/projector.safetensors and a DIR/{CONFIG_NAME} (layout: "
            "goalbank/adapters/openvla/tiny.py), then pass -O checkpoint=DIR",
        )
    cfg = OpenVLAStyleConfig.load(checkpoint)
    lm_dir = checkpoint / "language_model"
    if not (checkpoint / "projector.safetensors").is_file() or not lm_dir.is_dir():
        raise NotFoundError(
            f"{checkpoint} lacks language_model/ or projector.safetensors", hint="re-export the checkpoint"
        )
    lm = AutoModelForCausalLM.from_pretrained(str(lm_dir), dtype=torch.float32)
    tokenizer = AutoTokenizer.from_pretrained(str(lm_dir))
    model = OpenVLAStyle(cfg, lm)
    model.projector.load_state_dict(load_file(str(checkpoint / "projector.safetensors")))
    return model, tokenizer  # -O device/dtype move it afterwards (goalbank.placement)


@reports_build_options
def load_adapter(spec: Any = None, **options: Any) -> OpenVLAAdapter:
    allowed = {"checkpoint", "row_batch"}  # device and dtype: every adapter's (goalbank.placement)
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise GoalbankError(
            f"unknown openvla option {unknown[0]!r}", hint=f"options: {', '.join(sorted(allowed))}"
        )
    ref = str(options.get("checkpoint") or DEFAULT_CHECKPOINT)
    try:
        checkpoint = resolve_pretrained(ref, "OpenVLA-style checkpoint")
    except MissingDependencyError as e:
        raise MissingDependencyError(
            e.message,
            hint="OpenVLA-7B cannot be fetched here (15 GB, modeling code from the hub via trust_remote_code); "
            "on a machine with access export it to the layout of goalbank/adapters/openvla/tiny.py "
            "(language_model/, projector.safetensors, goalbank_openvla.json) and pass -O checkpoint=DIR",
        ) from None
    model, tokenizer = load_model(checkpoint)
    prompt = spec.prompt["text"] if spec is not None and spec.prompt.get("kind") == "text" else None
    return OpenVLAAdapter(model, tokenizer, prompt=prompt, row_batch=int(options.get("row_batch", 64)))
