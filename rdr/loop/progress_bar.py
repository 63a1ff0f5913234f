"""How a run shows its progress on stderr (progress=true): a tqdm bar on a terminal; where stderr is a file or a
pipe (a redirected log, SLURM's output file), one line per evaluation, since a bar's carriage-return frames would
fill the file with redrawn bars."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

from rdr.messages.wording import duration


class TerminalBar:
    """tqdm's bar (or nothing, when disabled)."""

    def __init__(self, total: int, initial: int, desc: str, enabled: bool) -> None:
        self.bar = tqdm(total=total, initial=initial, disable=not enabled, unit="step", dynamic_ncols=True,
                        mininterval=1.0, desc=desc)

    def advance(self, step: int) -> None:
        self.bar.update(step - self.bar.n)

    def evaluated(self, step: int, value: float) -> None:
        self.bar.set_postfix(eval=f"{value:.2f}", refresh=False)

    def close(self) -> None:
        self.bar.close()


class EvaluationLines:
    """One line per evaluation: `darc nav2d_v1: step 2000/10000 (20%), eval -0.29, 41 steps/s, 3 min left`."""

    def __init__(self, total: int, initial: int, desc: str) -> None:
        self.total, self.initial, self.desc = total, initial, desc
        self.started = time.perf_counter()

    def advance(self, step: int) -> None:
        pass

    def evaluated(self, step: int, value: float) -> None:
        rate = (step - self.initial) / max(time.perf_counter() - self.started, 1e-9)
        left = f", {duration((self.total - step) / rate / 3600)} left" if step < self.total and rate > 0 else ""
        print(f"{self.desc}: step {step}/{self.total} ({100 * step // self.total}%), eval {value:.2f}, "
              f"{rate:.0f} steps/s{left}", file=sys.stderr, flush=True)

    def close(self) -> None:
        pass


def run_progress(total: int, initial: int, desc: str, enabled: bool) -> TerminalBar | EvaluationLines:
    """The display of a run that starts at step `initial` of `total`."""
    if enabled and not sys.stderr.isatty():
        return EvaluationLines(total, initial, desc)
    return TerminalBar(total, initial, desc, enabled)
