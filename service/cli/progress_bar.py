"""A plain-text progress bar for jobs (CLI ``submit --wait`` and ``run``), on stderr.

On a terminal the bar redraws one line in place; otherwise (a pipe, a CI
log) it prints a new line when the job has made progress, at most every
``min_interval_s`` seconds, and always the last state.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any, TextIO


def _format_value(value: Any) -> str:
    """A best value in 4 significant digits (``-`` when unknown)."""
    if value is None:
        return "-"
    try:
        value = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(value):
        return str(value)
    return f"{value:.4g}"


def _format_seconds(seconds: float) -> str:
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


class ProgressBar:
    """Shows iterations, evaluations vs budget and the best value of one job.

    Parameters
    ----------
    budget: the job spec's ``budget`` dict (its ``max_evaluations`` / ``max_iterations`` are shown as totals).
    stream: where to write (default ``sys.stderr``).
    width: characters of the bar itself.
    min_interval_s: least seconds between two printed lines when the stream is not a terminal.
    """

    def __init__(self, budget: dict[str, Any] | None = None, *, stream: TextIO | None = None,
                 width: int = 24, min_interval_s: float = 2.0) -> None:
        self.budget = budget if isinstance(budget, dict) else {}
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.min_interval_s = min_interval_s
        self.interactive = bool(getattr(self.stream, "isatty", lambda: False)())
        self._start = time.monotonic()
        self._last_line = ""
        self._last_key: tuple | None = None
        self._last_print = -math.inf

    def line(self, progress: dict[str, Any], best_value: Any = None, state: str | None = None) -> str:
        """The text of the bar for a ``progress`` dict ``{iterations, evaluations, fraction, ...}``."""
        fraction = progress.get("fraction")
        fraction = min(max(float(fraction), 0.0), 1.0) if isinstance(fraction, (int, float)) else 0.0
        filled = int(round(fraction * self.width))
        bar = "#" * filled + "." * (self.width - filled)
        iterations = progress.get("iterations", 0)
        max_it = self.budget.get("max_iterations")
        evaluations = progress.get("evaluations", 0)
        max_ev = self.budget.get("max_evaluations")
        parts = [
            f"[{bar}] {fraction * 100:3.0f}%",
            f"iter {iterations}" + (f"/{max_it}" if max_it else ""),
            f"evals {evaluations}" + (f"/{max_ev}" if max_ev else ""),
            f"best {_format_value(best_value)}",
            _format_seconds(time.monotonic() - self._start),
        ]
        if state:
            parts.append(state)
        return " | ".join(parts)

    def update(self, progress: dict[str, Any], best_value: Any = None, state: str | None = None,
               *, final: bool = False) -> None:
        """Show the job's progress now (throttled when not on a terminal unless ``final``)."""
        text = self.line(progress, best_value, state)
        if self.interactive:
            pad = " " * max(len(self._last_line) - len(text), 0)
            self.stream.write("\r" + text + pad + ("\n" if final else ""))
        else:
            key = (progress.get("iterations"), progress.get("evaluations"), best_value, state)
            now = time.monotonic()
            if key == self._last_key:
                return
            if not final and now - self._last_print < self.min_interval_s:
                return
            self._last_key, self._last_print = key, now
            self.stream.write(text + "\n")
        self._last_line = text
        self.stream.flush()

    def update_job(self, job: dict[str, Any], *, final: bool = False) -> None:
        """Show a job dict as the REST API returns it."""
        best = job.get("best") or {}
        self.update(job.get("progress") or {}, best.get("value"), job.get("state"), final=final)
