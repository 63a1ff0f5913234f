"""Python 3.14 and hydra-core 1.3: delete this module once the hydra-core floor in pyproject.toml is a
release with the fix (hydra PR #3147; hydra-core 1.3.8 does not have it).

Python 3.14's argparse checks every help string as the argument is added (`'%' in help`). Hydra's
`--shell-completion` passes a lazy help object that is not a str (LazyCompletionHelp), so every Hydra
app dies with "badly formed help string" before it parses an argument (hydra issue #3121). The shim lets
that check skip help values that are not strings; strings are still checked. It does nothing on a Python
without the check, or where hydra's parser already passes it.
"""

from __future__ import annotations

import argparse


def hydra_parser_builds() -> bool:
    """Whether hydra's command-line parser can be built under this Python's argparse."""
    from hydra._internal.utils import get_args_parser

    try:
        get_args_parser()
    except ValueError:
        return False
    return True


def allow_lazy_help() -> bool:
    """Install the shim where it is needed; whether it was installed now."""
    check = getattr(argparse.ArgumentParser, "_check_help", None)
    if check is None or getattr(check, "skips_lazy_help", False) or hydra_parser_builds():
        return False

    def check_string_help(self: argparse.ArgumentParser, action: argparse.Action) -> None:
        if action.help is None or isinstance(action.help, str):
            check(self, action)

    check_string_help.skips_lazy_help = True
    argparse.ArgumentParser._check_help = check_string_help
    return True
