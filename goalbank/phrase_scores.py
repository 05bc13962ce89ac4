"""Score phrasings of a task without tuning: the prompt, the canonical phrase, any text.

Every phrase is evaluated on the same held-out seeds with the same salt as `goalbank tune`'s
final evaluation, so each score is paired with the prompt's and the difference gets a paired CI
(`goalbank score TASK "my phrasing"`). Nothing is written to a bank.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from goalbank.errors import TaskSpecError
from goalbank.evaluate import evaluate_goal
from goalbank.pools.run_pools import RunPools
from goalbank.stats import Estimate, mean_ci, paired_diff_ci, paired_test, relative_improvement
from goalbank.tasks import TaskSpec


@dataclass
class PhraseScore:
    """One phrase on one split, with its paired difference from the task's own prompt."""

    label: str  # "prompt", "canonical", "paraphrase" or "phrase"
    text: str
    split: str
    estimate: Estimate
    diff_vs_prompt: Estimate | None
    p_vs_prompt: float | None
    relative: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "text": self.text, "split": self.split, "estimate": self.estimate.to_dict(),
                "diff_vs_prompt": self.diff_vs_prompt.to_dict() if self.diff_vs_prompt else None,
                "p_vs_prompt": self.p_vs_prompt, "relative_improvement": self.relative}


def phrases_to_score(spec: TaskSpec, texts: list[str], canonical: bool = True,
                     paraphrases: bool = False) -> list[tuple[str, str]]:
    """(label, text): the prompt first (the baseline of every difference), then the canonical
    phrase where the spec records one, the spec's paraphrases if asked, then the user's texts
    in order, without repeats."""
    if spec.prompt.get("kind", "text") != "text" or "text" not in spec.prompt:
        raise TaskSpecError(f"task {spec.name!r} has a {spec.prompt.get('kind')!r} prompt; only text prompts can be scored "
                            "by phrase", hint="score a video prompt's goal with `goalbank eval --baseline` after a tune")
    out = [("prompt", spec.prompt["text"])]
    if canonical and spec.canonical_prompt:
        out.append(("canonical", spec.canonical_prompt))
    if paraphrases:
        out += [("paraphrase", t) for t in spec.prompt.get("paraphrases", [])]
    out += [("phrase", t) for t in texts]
    seen: set[str] = set()
    return [(label, t) for label, t in out if not (t in seen or seen.add(t))]


def score_phrases(spec: TaskSpec, adapter: Any, phrases: list[tuple[str, str]], episodes: int, *,
                  envs: int = 64, workers: int = 0, pool: str = "process", progress: Any = None) -> list[PhraseScore]:
    """Each phrase's goal on `episodes` held-out seeds of every eval split, paired with the prompt's."""
    values: dict[tuple[str, str], np.ndarray] = {}
    with RunPools(spec, envs, workers, pool) as pools:  # one pool per split for every phrase, as a tune keeps
        for _, text in phrases:
            goal = adapter.initial_goal({**spec.prompt, "text": text})
            for split in spec.eval:
                values[text, split] = evaluate_goal(adapter, spec, goal, split, episodes, envs=envs, workers=workers,
                                                    pool=pool, progress=progress, label=text, pools=pools).values
    base_text = phrases[0][1]
    out = []
    for label, text in phrases:
        for split in spec.eval:
            v, base = values[text, split], values[base_text, split]
            est = mean_ci(v)
            first = text == base_text
            out.append(PhraseScore(label, text, split, est, None if first else paired_diff_ci(v, base),
                                   None if first else paired_test(v, base),
                                   None if first else relative_improvement(float(base.mean()), est.mean)))
    return out


def plot_scores(scores: list[PhraseScore], path: Any, task: str) -> Any:
    """Each phrase's score per split with its 95% CI (a person compares bars faster than rows)."""
    from pathlib import Path

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    texts = list(dict.fromkeys(s.text for s in scores))
    splits = list(dict.fromkeys(s.split for s in scores))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(texts) + 2), 3.8))
    width = 0.8 / len(splits)
    for j, split in enumerate(splits):
        rows = [next(s for s in scores if s.text == t and s.split == split) for t in texts]
        x = np.arange(len(texts)) + (j - (len(splits) - 1) / 2) * width
        means = np.array([r.estimate.mean for r in rows])
        err = np.array([[r.estimate.mean - r.estimate.lo for r in rows], [r.estimate.hi - r.estimate.mean for r in rows]])
        ax.bar(x, means, width, yerr=err, capsize=3, label=split)
    labels = [t if len(t) <= 28 else t[:27] + "…" for t in texts]
    ax.set_xticks(range(len(texts)), labels, fontsize=7, rotation=15)
    ax.set_ylabel("score (95% CI)")
    ax.set_title(f"goalbank score: {task}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


__all__ = ["PhraseScore", "phrases_to_score", "plot_scores", "score_phrases"]
