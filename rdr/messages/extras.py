"""The optional packages and the pyproject.toml extra that installs each: one message for every command that
needs one that is missing, `WHAT needs the PACKAGE package: pip install -e ".[EXTRA]"`."""

from __future__ import annotations

import importlib.util

# import name -> (the package's name on PyPI, the extra of pyproject.toml that installs it)
EXTRAS = {
    "optuna": ("optuna", "tune"),
    "sqlalchemy": ("sqlalchemy", "tune"),
    "tensorboard": ("tensorboard", "tensorboard"),
    "wandb": ("wandb", "wandb"),
    "mlflow": ("mlflow", "mlflow"),
    "imageio_ffmpeg": ("imageio-ffmpeg", "render"),
}


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def hint(what: str, module: str) -> str:
    """`logger=wandb needs the wandb package: pip install -e ".[wandb]"`."""
    package, extra = EXTRAS[module]
    return f'{what} needs the {package} package: pip install -e ".[{extra}]"'


def missing(what: str, *modules: str) -> str | None:
    """The hint for the first of `modules` that is not installed; None if all are."""
    return next((hint(what, module) for module in modules if not installed(module)), None)

