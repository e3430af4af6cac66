"""Progress lines of a bench run on stderr."""

from __future__ import annotations

import sys
import time
from typing import Callable


class Progress:
    """Progress lines on stderr: ``bench [  12.3 s] stage: what``."""

    def __init__(self, quiet: bool = False) -> None:
        self.t0 = time.perf_counter()
        self.quiet = quiet

    def elapsed(self) -> float:
        """Seconds since the run started."""
        return time.perf_counter() - self.t0

    def __call__(self, msg: str) -> None:
        if not self.quiet:
            print(f"bench [{self.elapsed():6.1f} s] {msg}", file=sys.stderr, flush=True)

    def bake_callback(self, label: str) -> Callable[[str, float], None]:
        """A ``bake(progress=...)`` callback printing each bake stage once."""
        seen: set[str] = set()

        def cb(what: str, frac: float) -> None:
            stage = what.split(" ")[0]
            if stage not in seen:
                seen.add(stage)
                self(f"{label}: {what}")

        return cb
