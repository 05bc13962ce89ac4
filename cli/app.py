"""The `goalbank` command: one typer app, one module per command group."""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import warnings

import typer
from goalbank.cli import (
    bank_commands,
    eval_commands,
    label_commands,
    reproduce_commands,
    rollout_commands,
    run_commands,
    score_commands,
    task_commands,
    tune_commands,
)
from goalbank.cli.common import fail

from goalbank.errors import GoalbankError

# pygame (imported by minigrid and gym-pusht) warns about pkg_resources on import: not ours to fix
warnings.filterwarnings("ignore", message="pkg_resources is deprecated", category=UserWarning)

app = typer.Typer(
    name="goalbank",
    help="Versioned per-task latent goals for frozen goal-conditioned policies (Preference Goal Tuning).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
bank_commands.register(app)
tune_commands.register(app)
tune_commands.register_sequence(app)
task_commands.register(app)
eval_commands.register(app)
rollout_commands.register(app)
reproduce_commands.register(app)
score_commands.register(app)
run_commands.register(app)
label_commands.register(app)


def main() -> None:
    """Entry point: run the app, turning goalbank errors into a message and an exit code.
    `kill -USR1 PID` prints where every thread of a long command is, without stopping it."""
    if hasattr(signal, "SIGUSR1"):  # not on Windows
        with contextlib.suppress(AttributeError, ValueError, OSError, RuntimeError):  # stderr without a file
            faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        rc = app(standalone_mode=False)
        if isinstance(rc, int) and rc:  # click returns typer.Exit codes in non-standalone mode
            raise SystemExit(rc)
    except GoalbankError as e:
        try:
            fail(e)
        except typer.Exit as ex:
            raise SystemExit(ex.exit_code) from None
    except typer.Exit as e:
        raise SystemExit(e.exit_code) from None
    except typer.Abort:
        raise SystemExit(130) from None
    except Exception as e:  # usage errors: typer's own copy of click (typer >= 0.24), or click's
        if is_usage_error(e):
            e.show()  # type: ignore[attr-defined]
            raise SystemExit(getattr(e, "exit_code", 2)) from None
        raise


def is_usage_error(e: Exception) -> bool:
    """typer >= 0.24 vendors click (its errors derive from typer.TyperException); older typer
    raises click's own, and click is then installed because typer needs it."""
    vendored = getattr(typer, "TyperException", None)  # absent before typer 0.24
    if vendored is not None and isinstance(e, vendored) and hasattr(e, "show"):
        return True
    try:
        import click
    except ImportError:
        return False
    return isinstance(e, click.ClickException)


if __name__ == "__main__":
    main()
