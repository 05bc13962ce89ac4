"""Reference videos of Minecraft tasks, shared by GROOT (always video-conditioned) and STEVE-1
(with `-O prompt_kind=video`). A task spec may name a bare file name; users keep the videos
(PGT's reference_videos/) in a folder of their own."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from goalbank.errors import InvalidGoalError, NotFoundError

VIDEO_HINT = (
    "put the task's reference video (PGT's reference_videos/, e.g. collect_obsidian.mp4) in a folder "
    "and pass -O videos=DIR or set GOALBANK_MINECRAFT_VIDEOS"
)


def resolve_video(prompt: dict[str, Any], videos: str | None, policy: str = "GROOT") -> Path:
    """The task's reference video: its own path if it exists, else its file name in `videos`
    (or $GOALBANK_MINECRAFT_VIDEOS)."""
    raw = prompt.get("video") or prompt.get("path")
    if not raw:
        raise InvalidGoalError(f"this task has no reference video, and {policy} needs one", hint=VIDEO_HINT)
    path = Path(raw)
    if path.is_file():
        return path
    folder = videos or os.environ.get("GOALBANK_MINECRAFT_VIDEOS")
    if folder and (Path(folder).expanduser() / path.name).is_file():
        return Path(folder).expanduser() / path.name
    raise NotFoundError(f"reference video {path.name} not found", hint=VIDEO_HINT)
