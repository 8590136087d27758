"""The project's benchmarks, one module per figure group, gathered by ``tools/bench``.

Each module has ``measure(quick: bool = False) -> dict`` returning its figures (µs unless the key
says otherwise, medians with p99 where there is a distribution) and, in quick mode, pass/fail of
the ratios it checks against their targets (never an absolute time: machines are shared).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def print_figures(figures: dict[str, Any], json_path: str | None = None) -> None:
    """The command-line end of a benchmark module: the figures as JSON on stdout, and into
    ``json_path`` too when given."""
    text = json.dumps(figures, indent=2)
    print(text)
    if json_path:
        Path(json_path).write_text(text)
