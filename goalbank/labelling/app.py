"""The labelling page's server (Starlette): two episodes side by side, one answer per request.

Security, because a rater's machine is shared with other software:
- it binds 127.0.0.1 unless told otherwise, and every request must carry the session's random
  token (`?token=` for the page and its frames, the `X-Goalbank-Token` header for answers);
- answers must be JSON posts with that header, from the page's own origin: a cross-site form
  post can set neither, so it is refused;
- frames are looked up by item id in the session's own index, never built from a path in the
  request, so nothing outside the run folder can be read;
- a malformed answer gets a 400 with what was wrong, and nothing is written.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Route

from goalbank.errors import GoalbankError
from goalbank.labelling.choice import next_comparison, next_pair
from goalbank.labelling.store import ANSWERS, Label, LabelStore

PAGE = Path(__file__).with_name("page.html")
HEADER = "x-goalbank-token"


@dataclass
class Item:
    id: str
    frames_dir: Path
    frames: int


@dataclass
class LabelSession:
    """What one `goalbank label` serves: the items, how pairs are drawn, where labels go."""

    title: str
    items: dict[str, Item]
    store: LabelStore
    mode: str = "tune"  # "tune": any two rollouts; "compare": the fixed pairs, sides hidden
    pairs: list[tuple[str, str]] = field(default_factory=list)
    token: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    pair_rule: str = "uncertain"  # a tuning round's rule (goalbank.labelling.choice.PAIR_RULES)

    def next_for(self, rater: str, labels: list[Label]) -> tuple[str, str] | None:
        if self.mode == "compare":
            return next_comparison(self.pairs, labels, rater)
        return next_pair(sorted(self.items), labels, rater, self.pair_rule)

    def allowed(self, left: str, right: str) -> bool:
        if left not in self.items or right not in self.items or left == right:
            return False
        return self.mode != "compare" or frozenset((left, right)) in {frozenset(p) for p in self.pairs}


def refuse(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def token_ok(session: LabelSession, request: Request, header: bool) -> bool:
    given = request.headers.get(HEADER) if header else request.query_params.get("token")
    return given is not None and secrets.compare_digest(given.encode(), session.token.encode())


def same_origin(request: Request) -> bool:
    origin = request.headers.get("origin")
    return origin is None or origin == f"{request.url.scheme}://{request.url.netloc}"


async def answer_body(session: LabelSession, request: Request) -> dict[str, Any] | JSONResponse:
    """The JSON body of an answer from the page itself, or the refusal to send back."""
    if not token_ok(session, request, header=True) or not same_origin(request):
        return refuse(403, "answers come from the labelling page itself (token header, same origin)")
    if request.headers.get("content-type", "").split(";")[0] != "application/json":
        return refuse(415, "send the answer as JSON")
    try:
        body = await request.json()
    except ValueError:
        return refuse(400, "the body is not JSON")
    if not isinstance(body, dict) or not str(body.get("rater", "")).strip():
        return refuse(400, 'send {"rater": NAME, ...}')
    return body


class LabelRoutes:
    """The page, its frames and the three API calls, for one session."""

    def __init__(self, session: LabelSession) -> None:
        self.session = session
        self.html = PAGE.read_text().replace("{{title}}", session.title)  # read once, not per request

    async def page(self, request: Request) -> Response:
        if not token_ok(self.session, request, header=False):
            return HTMLResponse("<p>Open the address `goalbank label` printed (it carries the session token).</p>",
                                status_code=403)
        return HTMLResponse(self.html)

    async def frame(self, request: Request) -> Response:
        if not token_ok(self.session, request, header=False):
            return refuse(403, "missing or wrong token")
        item = self.session.items.get(request.path_params["item"])
        n = request.path_params["n"]
        if item is None or not 0 <= n < item.frames:
            return refuse(404, "no such frame")
        return FileResponse(item.frames_dir / f"{n:04d}.png", media_type="image/png")

    async def next_pair(self, request: Request) -> Response:
        if not token_ok(self.session, request, header=True):
            return refuse(403, "missing or wrong token")
        rater = request.query_params.get("rater", "").strip()
        if not rater:
            return refuse(400, "say who is labelling: ?rater=NAME")
        labels = self.session.store.labels()  # read once for the choice and the count
        pair = self.session.next_for(rater, labels)
        done = sum(1 for lab in labels if lab.rater == rater)
        if pair is None:
            return JSONResponse({"finished": True, "done": done})
        left, right = (self.session.items[i] for i in pair)
        return JSONResponse({"left": {"id": left.id, "frames": left.frames},
                             "right": {"id": right.id, "frames": right.frames}, "done": done,
                             "mode": self.session.mode})

    async def label(self, request: Request) -> Response:
        body = await answer_body(self.session, request)
        if isinstance(body, JSONResponse):
            return body
        left, right, answer = body.get("left"), body.get("right"), body.get("answer")
        if answer not in ANSWERS:
            return refuse(400, f"answer must be one of {', '.join(ANSWERS)}")
        if not (isinstance(left, str) and isinstance(right, str) and self.session.allowed(left, right)):
            return refuse(400, "that pair is not one this session shows")
        try:
            label = self.session.store.add(str(body["rater"]).strip(), left, right, answer, self.session.mode)
        except GoalbankError as e:
            return refuse(400, e.message)
        return JSONResponse({"ok": True, "id": label.id})

    async def undo(self, request: Request) -> Response:
        body = await answer_body(self.session, request)
        if isinstance(body, JSONResponse):
            return body
        undone = self.session.store.undo(str(body["rater"]).strip())
        return JSONResponse({"undone": None if undone is None else
                             {"left": undone.left, "right": undone.right, "answer": undone.answer}})


def create_app(session: LabelSession) -> Starlette:
    routes = LabelRoutes(session)
    return Starlette(routes=[
        Route("/", routes.page),
        Route("/frames/{item}/{n:int}.png", routes.frame),
        Route("/api/next", routes.next_pair),
        Route("/api/label", routes.label, methods=["POST"]),
        Route("/api/undo", routes.undo, methods=["POST"]),
    ])
