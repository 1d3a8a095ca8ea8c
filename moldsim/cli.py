"""The ``moldsim`` command: one group, one module per subcommand in
:mod:`moldsim.commands`.

Each command module defines a ``click`` command object named ``command``; modules are
discovered at start-up, and import their heavy dependencies (mitsuba, torch, cadquery)
inside the command body so that ``moldsim --help`` stays fast.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import click

from moldsim import __version__
from moldsim.errors import MoldsimError


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings from our code reach a CLI user as one line, without source lines."""
    click.echo(f"moldsim: warning: {message}", err=True)


class _Group(click.Group):
    """Turns :class:`MoldsimError` into one line on stderr and exit status 2."""

    def invoke(self, ctx):
        import warnings

        warnings.showwarning = _one_line_warning
        try:
            return super().invoke(ctx)
        except MoldsimError as exc:
            click.echo(f"moldsim: error: {exc}", err=True)
            sys.exit(2)
        except OSError as exc:  # the environment (a full disk, a vanished file), not a bug: one line
            where = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"moldsim: error: {where}{exc.strerror or exc}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("moldsim: interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="moldsim")
def main():
    """Synthetic polarimetric datasets of molded cross markers on CFRP, and the
    detector + sub-pixel refiner scored against their exact ground truth.

    Units: millimetres and degrees in every config and flag; pixel coordinates have
    x right, y down, integer = pixel centre.
    """


def _register_commands() -> None:
    import moldsim.commands as pkg

    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"moldsim.commands.{info.name}")
        cmd = getattr(module, "command", None)
        if isinstance(cmd, click.Command):
            main.add_command(cmd)


_register_commands()


if __name__ == "__main__":
    main()
