"""`goalbank reproduce`: the paper's experiments on the embedded default, one command, one report.

config.py (the shared protocol and budgets), runs.py (one method on one task and seed), cells.py
(resumable results), experiments/ (one file per experiment), report.py (the report folder).
"""
