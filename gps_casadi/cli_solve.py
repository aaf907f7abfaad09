"""CLI verbs for solving and learning (filled in by the PTR and GPS rooms)."""
from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add the solve / run / rollout verbs (none yet)."""
