"""The ``graspfield`` command line.

Each command group lives in its own module under ``training/commands``; those
modules import their heavy dependencies inside the command functions, so
``graspfield --help`` stays fast.
"""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(help="graspfield: grasping fields for human grasps.", no_args_is_help=True)

# (name, module, attribute, help). A module missing at import time is skipped
# so that partially installed environments still get a working CLI.
_GROUPS: list[tuple[str, str, str, str]] = [
    ("hand", "training.commands.hand", "app", "Open hand model: build and render."),
    ("data", "training.commands.data", "app", "Synthetic dataset: build, stats."),
]
_COMMANDS: list[tuple[str, str, str]] = [
    ("train", "training.commands.train", "train"),
    ("generate", "training.commands.generate", "generate"),
    ("eval", "training.commands.evaluate", "evaluate"),
    ("eval-field", "training.commands.field_eval", "field_eval"),
    ("fit-prior", "training.commands.prior", "fit_prior"),
    ("bench", "training.commands.bench", "bench"),
    ("serve", "training.commands.serve", "serve"),
]


def _register() -> None:
    for name, module, attr, help_text in _GROUPS:
        try:
            sub = getattr(importlib.import_module(module), attr)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        app.add_typer(sub, name=name, help=help_text)
    for name, module, attr in _COMMANDS:
        try:
            fn = getattr(importlib.import_module(module), attr)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        app.command(name=name)(fn)


_register()


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
