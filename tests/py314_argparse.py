"""Python 3.14's argparse help check, reproduced on older Pythons, for testing rdr/commands/hydra_compat.py here.

From 3.14, `add_argument` checks the new action's help before adding it (`ArgumentParser._check_help`): the
formatter looks for '%' in the help string and expands it, and any ValueError, TypeError or KeyError
becomes ValueError("badly formed help string"). A help value that is not a str fails at `'%' in help`."""

import argparse


def check_help(self, action: argparse.Action) -> None:
    if action.help and hasattr(self, "_get_formatter"):  # argument groups have no formatter: not checked
        formatter = self._get_formatter()
        try:
            if "%" in formatter._get_help_string(action):
                formatter._expand_help(action)
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError("badly formed help string") from exc


def install(setattr_=setattr) -> None:
    """Give this Python's argparse the check; pass partial(monkeypatch.setattr, raising=False) to undo it after
    a test."""
    original = argparse._ActionsContainer.add_argument

    def add_argument(self, *args, **kwargs):
        action = original(self, *args, **kwargs)
        self._check_help(action)
        return action

    setattr_(argparse._ActionsContainer, "_check_help", check_help)
    setattr_(argparse._ActionsContainer, "add_argument", add_argument)
