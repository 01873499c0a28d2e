"""The ground station's command line: Typer apps only (parse, call one function, render with rich).

Every user mistake ends in one line on stderr and exit code 2; a failed solve or run, exit code 1.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

land_app = typer.Typer(help="Time-optimal landing onto moving platforms: plan, fly, review.",
                       no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
rig_app = typer.Typer(help="Drive the landing deck (heave stepper, roll and pitch servos) over CAN.",
                      no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

out = Console()
err = Console(stderr=True)


def fail(message: str, code: int = 2) -> None:
    """Print one line naming what was wrong and exit (2: the user's input, 1: a failed run)."""
    err.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


# ==== planner (issue 2) =======================================================================
# ==== end planner =============================================================================

# ==== vehicle and controller (issue 3) ========================================================
# ==== end vehicle and controller ==============================================================

# ==== rig (issue 4) ===========================================================================
# ==== end rig =================================================================================

# ==== mocap (issue 5) =========================================================================
# ==== end mocap ===============================================================================

# ==== review (issue 6) ========================================================================
# ==== end review ==============================================================================

# ==== fly (issue 7) ===========================================================================
# ==== end fly =================================================================================


def main() -> None:  # pragma: no cover - entry for `python cli.py`
    land_app()


if __name__ == "__main__":  # pragma: no cover
    main()
