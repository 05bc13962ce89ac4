"""A scripted rater: stands in for a person in the tests and the demo, through the real page.

It opens the labelling page in a browser, and for each pair shown reads the two item ids the
page displays, scores each episode with a hidden criterion (computed from the episode, never
seen by tuning), and answers with the keyboard like a person: left, right, or equal on a tie.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def answer_for(left: float, right: float) -> str:
    return "ArrowLeft" if left > right else "ArrowRight" if right > left else "ArrowUp"


def label_pairs(page: Any, url: str, score: Callable[[str], float], limit: int, timeout_ms: int = 20_000) -> int:
    """Answer up to `limit` pairs on the page at `url`; returns how many were answered."""
    page.goto(url)
    page.wait_for_function("document.body.dataset.done !== undefined || "
                           "document.getElementById('status').textContent.startsWith('All done')", timeout=timeout_ms)
    answered = 0
    while answered < limit:
        if page.evaluate("document.getElementById('status').textContent.startsWith('All done')"):
            break
        done = page.evaluate("document.body.dataset.done")
        left, right = page.evaluate("[document.body.dataset.left, document.body.dataset.right]")
        page.keyboard.press(answer_for(score(left), score(right)))
        page.wait_for_function(f"document.body.dataset.done !== '{done}' || "
                               "document.getElementById('status').textContent.startsWith('All done')",
                               timeout=timeout_ms)
        answered += 1
    return answered
