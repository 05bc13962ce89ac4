"""People ranking rollouts: a local labelling page, its durable label log, pair choice, ratings.

`store.py` keeps every answer (fsync'd JSON lines, undo as its own record), `choice.py` picks
the next pair to show, `ratings.py` turns judgements into TrueSkill-style ratings (openskill),
`media.py` renders an episode's frames, `app.py` is the Starlette app behind `goalbank label`.
"""
