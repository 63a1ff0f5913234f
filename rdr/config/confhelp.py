"""The config groups section of `--help` (hydra.help.template in conf/config.yaml): every option of the groups
a user picks from, with the first comment line of its yaml as its description. The structured configs (group
schemas/, not files) and the internal algo_env group are not listed."""

from __future__ import annotations

import importlib.resources
import re
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # importlib.resources.abc is Python 3.11's; 3.10 has the same class in importlib.abc
    from importlib.resources.abc import Traversable

# (group, what its options are), in the order --help lists them; a group without a folder is left out.
GROUPS = (("algo", "algorithms"), ("env", "tasks"), ("budget", "budgets"), ("experiment", "experiments"),
          ("launcher", "launchers"), ("logger", "loggers"))
WIDTH = 120  # one line per option
ABBREVIATIONS = ("al.", "Fig.", "e.g.", "i.e.")  # a full stop that ends no sentence


def description(text: str) -> str:
    """The first sentence of a yaml file's leading comment, past Hydra directives (`# @package ...`) and
    up to an indented example line."""
    words = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        comment = line[1:]
        if comment.strip().startswith("@"):
            continue
        if comment.startswith("   ") or (words and not comment.strip()):
            break
        words += comment.split()
    paragraph = " ".join(words)
    for end in re.finditer(r"\.(\s|$)", paragraph):
        if not paragraph[:end.start() + 1].endswith(ABBREVIATIONS):
            return paragraph[:end.start() + 1]
    return paragraph


def groups_help(root: Traversable) -> str:
    """One block per group, one line per option: `  name  description` (cut to WIDTH)."""
    blocks = []
    for group, title in GROUPS:
        folder = root / group
        if not folder.is_dir():
            continue
        options = sorted((f for f in folder.iterdir() if f.name.endswith(".yaml")), key=lambda f: f.name)
        names = [f.name[:-len(".yaml")] for f in options]
        width = max(map(len, names)) + 2
        lines = [f"  {name:<{width}}" + textwrap.shorten(description(f.read_text()), WIDTH - width - 2,
                                                          placeholder=" ...") for name, f in zip(names, options)]
        blocks.append(f"{title} ({group}=):\n" + "\n".join(lines))
    return "\n\n".join(blocks)


def main_config_root() -> Traversable:
    """The folder of the app's own configs in this Hydra run: conf/ for launch.py, rdr_conf for rdr-train (and
    outside a Hydra run, e.g. where a composed config is resolved whole)."""
    from hydra.core.hydra_config import HydraConfig

    sources = [s for s in HydraConfig.get().runtime.config_sources if s.provider == "main"] \
        if HydraConfig.initialized() else []
    if sources and sources[0].schema == "file":
        return Path(sources[0].path)
    return importlib.resources.files(sources[0].path if sources else "rdr_conf")


def config_groups_help() -> str:
    """The resolver behind ${rdr_config_groups:}. `$` is doubled: Hydra fills the template with string.Template."""
    return groups_help(main_config_root()).replace("$", "$$")
