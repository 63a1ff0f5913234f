"""What a run does on a preemption signal or Ctrl-C: PreemptionGuard turns the signal into a checkpoint at the
step it arrives (Preempted), then hands it on; a second Ctrl-C stops the run at once."""

from __future__ import annotations

import os
import signal
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rdr.loop.train import Trainer


def signal_name(signum: int) -> str:
    return "Ctrl-C (SIGINT)" if signum == signal.SIGINT else signal.Signals(signum).name


class Preempted(BaseException):
    """A preemption signal or Ctrl-C arrived; a checkpoint was saved at `step`."""

    def __init__(self, signum: int, step: int) -> None:
        super().__init__(f"{signal_name(signum)} at step {step}; checkpoint saved")
        self.signum, self.step = signum, step


class RunInterrupted(KeyboardInterrupt):
    """A Ctrl-C that a run has handled: its state is recorded and the way to resume printed, so whoever catches it
    (rdr.commands.launch, the tuner) only ends the process, without a traceback or a second message."""


class PreemptionGuard:
    """Turns SIGTERM, SIGUSR1 and SIGUSR2 (SLURM's preemption and time-limit warnings; submitit uses USR2) and
    SIGINT (Ctrl-C) into a flag that `check`, called by the loop after each step, acts on: the checkpoint is
    taken between two steps. A second Ctrl-C before then stops the run at once (KeyboardInterrupt). SIGINT is
    left alone where it is ignored (a job started in the background with `&` or nohup)."""

    SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2, signal.SIGINT)

    def __init__(self) -> None:
        self.signal: int | None = None
        self.previous: dict[int, object] = {}

    def __enter__(self) -> PreemptionGuard:
        if threading.current_thread() is threading.main_thread():  # handlers can only be set there
            for signum in self.SIGNALS:
                if signal.getsignal(signum) is not signal.SIG_IGN:
                    self.previous[signum] = signal.signal(signum, self._note)
        return self

    def _note(self, signum: int, frame: object) -> None:
        if signum == signal.SIGINT and self.signal is not None:
            raise KeyboardInterrupt  # the second Ctrl-C: stop now, without the checkpoint
        if self.signal is None:
            self.signal = signum
        if signum == signal.SIGINT:  # os.write: a print here could re-enter the progress bar's write to stderr
            os.write(2, b"\nCtrl-C: the run saves a checkpoint at this step and stops (Ctrl-C again stops it at once, "
                        b"and it resumes from its last checkpoint)\n")

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)

    def check(self, trainer: Trainer) -> None:
        """After a signal: checkpoint the run and stop it (Preempted)."""
        if self.signal is not None:
            trainer.save_checkpoint()
            raise Preempted(self.signal, trainer.progress.step)

    def pass_on(self, signum: int) -> None:
        """After the checkpoint: hand the signal to whoever handled it before (submitit requeues the job; Python's
        own Ctrl-C handler becomes RunInterrupted, which stops a sweep too), or end the process the way the signal
        would have."""
        handler = self.previous.get(signum)
        if handler is signal.default_int_handler:
            raise RunInterrupted
        if callable(handler):
            handler(signum, None)
        raise SystemExit(128 + signum)
