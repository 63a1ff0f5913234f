"""A SLURM job's result pickle, loaded only when no one but this user can have written it.

submitit's result pickle is unpickled by the launcher, and unpickling runs whatever code the file names: on a
cluster whose users share a group and a umask of 002, a sweep folder the group can write is a way into the account
of whoever launched the sweep. So a pickle is loaded only if it and every folder above it is owned by this user (or
root) and writable by no one else (a folder with the sticky bit, such as /tmp, protects what others put in it); a
pickle that does not decode is a refusal naming it, never a traceback.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any


class ResultRefused(Exception):
    """A job's result pickle was not loaded (writable by others) or could not be (damaged); the message names it."""


def writable_by_others(path: Path) -> str | None:
    """What lets another user change `path`: it or a folder above it owned by someone other than this user and root,
    or writable by group or others (a sticky folder aside); None when nothing does."""
    for place in (path, *path.absolute().parents):
        info = place.stat()
        if info.st_uid not in (os.getuid(), 0):
            return f"{place} belongs to user id {info.st_uid}"
        sticky = stat.S_ISDIR(info.st_mode) and info.st_mode & stat.S_ISVTX and place != path.parent
        if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not sticky:
            return f"{place} can be written by its group or by others (mode {stat.filemode(info.st_mode)})"
    return None


def job_result(job: Any, overrides: list[str]) -> Any:
    """The JobReturn of the job launched with `overrides`, as submitit's `job.results()[0]` gives it, from a pickle
    no one else can have written. submitit's UncompletedJobError and FailedJobError pass through: they say how the
    job ended."""
    from submitit.core.utils import FailedJobError, UncompletedJobError

    path = Path(job.paths.result_pickle)
    unsafe = writable_by_others(path)
    if unsafe:
        raise ResultRefused(f"{path} was not loaded: {unsafe}, and loading a result pickle runs code from it. "
                            f"Remove that write permission (chmod go-w) and rerun the same command: the run's own "
                            "files say how it ended")
    try:
        ret = job.results()[0]
    except (UncompletedJobError, FailedJobError):
        raise
    except Exception as err:  # a cut pickle (EOFError), a flipped byte (UnpicklingError, AttributeError, ...)
        detail = str(err).strip().splitlines()[0][:200] if str(err).strip() else "no detail"
        raise ResultRefused(f"{path} cannot be read as the job's result ({type(err).__name__}: {detail}): it was cut "
                            "short or changed after the job wrote it; nothing in it was used. The run's own files "
                            "say how it ended: rerun the same command") from None
    if list(getattr(ret, "overrides", None) or ()) != list(overrides):
        raise ResultRefused(f"{path} holds the result of another job (overrides {getattr(ret, 'overrides', None)}), "
                            "not of this one: it was replaced after the job wrote it; nothing in it was used. The "
                            "run's own files say how it ended: rerun the same command")
    return ret
