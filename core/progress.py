"""The run's progress display: one tqdm line per run, silent when disabled."""

from __future__ import annotations

import sys


class Progress:
    """Shows mission, phase, flight step and training epoch on one line (stderr)."""

    def __init__(self, total_missions: int, enabled: bool = True, desc: str = "missions") -> None:
        self.enabled = enabled
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total_missions, desc=desc, file=sys.stderr, dynamic_ncols=True)
        self._mission = ""

    def mission(self, mission: int, planner: str) -> None:
        self._mission = f"m{mission} {planner}"
        self._show("flying")

    def step(self, n: int, energy_left: int) -> None:
        self._show(f"step {n}, {energy_left} moves left")

    def epoch(self, epoch: int, loss: float) -> None:
        self._show(f"training epoch {epoch} loss {loss:.3f}")

    def phase(self, text: str) -> None:
        self._show(text)

    def mission_done(self, miou: float) -> None:
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix_str(f"{self._mission} mIoU {miou:.3f}")

    def skip(self, n: int) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def _show(self, text: str) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(f"{self._mission}: {text}", refresh=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
