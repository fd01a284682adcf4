"""The ``ett`` command line. Commands only: parsing, calling the library, printing.

Every domain error becomes one line on stderr and a non-zero exit code (2: bad input,
3: numerical failure, 4: not implemented yet, 130: interrupted); see :mod:`ettcli._errors`.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from ._errors import EttError

app = typer.Typer(
    name="ett",
    help="Event Transition Tensors: high-order polynomial models of neural ODEs at events.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

log = logging.getLogger("ett")


def _boundary(fn):
    """Turn domain exceptions into one-line errors and exit codes."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except EttError as exc:
            typer.echo(f"ett: error: {exc}", err=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            typer.echo("ett: interrupted; no output was written", err=True)
            raise typer.Exit(130) from None
        except (typer.Exit, typer.Abort):
            raise
        except MemoryError:
            typer.echo("ett: error: out of memory; lower expansion.order or the number of expansion variables",
                       err=True)
            raise typer.Exit(3) from None
        except Exception as exc:  # a bug, not a user error: one line, traceback on request
            if os.environ.get("ETT_DEBUG"):
                raise
            typer.echo(f"ett: internal error: {type(exc).__name__}: {' '.join(str(exc).split())} "
                       "(a bug in ett; rerun with ETT_DEBUG=1 for the traceback and report it)", err=True)
            raise typer.Exit(70) from None

    return wrapper


def _setup(quiet: bool, verbose: bool = False):
    from ._progress import Reporter, setup_logging

    setup_logging(quiet=quiet, verbose=verbose)
    return Reporter(enabled=not quiet)


def _cache(case, cache_dir: Optional[Path], no_cache: bool):
    from ._cache import IntegratorCache

    s = case.settings.cache
    directory = cache_dir or s.directory
    if directory is not None and cache_dir is None:
        directory = case.resolve(directory) if not Path(directory).expanduser().is_absolute() else directory
    return IntegratorCache(directory, enabled=s.enabled and not no_cache)


QUIET = typer.Option(False, "--quiet", "-q", help="Only warnings and errors on stderr; no progress.")
FORCE = typer.Option(False, "--force", "-f", help="Overwrite an existing output file.")
CACHE_DIR = typer.Option(None, "--cache-dir", help="Integrator cache directory (default: settings.cache.directory, "
                                                   "$ETT_CACHE_DIR, ~/.cache/ett).")
NO_CACHE = typer.Option(False, "--no-cache", help="Build integrators afresh and do not store them.")


@app.command()
@_boundary
def expand(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file."),
    output: str = typer.Option(..., "--output", "-o", help="ETT file to write (HDF5), or '-' for stdout."),
    order: Optional[int] = typer.Option(None, "--order", min=1, max=12, help="Override expansion.order."),
    force: bool = FORCE,
    cache_dir: Optional[Path] = CACHE_DIR,
    no_cache: bool = NO_CACHE,
    quiet: bool = QUIET,
    formulation: str = typer.Option("taylor", "--formulation",
                                    help="'taylor' (Taylor coefficients at the event, fast) or 'rescaled' (the "
                                         "paper's rescaled-time formulation, a cross-check)."),
):
    """Compute the ETTs (or STTs, for a fixed final time) of CASE and write an ETT file."""
    reporter = _setup(quiet)
    from ._atomic import check_writable
    from ._case import load_case
    from ._errors import InputError
    from ._ettfile import write_ett
    from ._system import build_system

    if formulation not in ("taylor", "rescaled"):
        raise InputError("--formulation", f"got {formulation!r}; use 'taylor' or 'rescaled'")
    if output != "-":
        check_writable(Path(output), force)
    case = load_case(case_file)
    if order is not None:
        case.model.expansion.order = order
    with reporter.stage("loading the case and building the system"):
        system = build_system(case)
    cache = _cache(case, cache_dir, no_cache)
    if formulation == "taylor":
        from ._expansion import expand as run
        ett = run(system, cache, progress=reporter)
    else:
        if not case.model.is_event:
            raise InputError("--formulation", "'rescaled' applies to event cases only; use 'taylor'")
        from ._expansion_rescaled import expand_rescaled
        with reporter.stage("expanding (rescaled-time formulation)"):
            ett = expand_rescaled(system, cache)
    write_ett(ett, output, force=force, extra={"case/yaml": case.text})
    if output != "-":
        log.info("wrote %s (%s map, order %d, %d variables, %d outputs, %d terms)", output, ett.kind, ett.order,
                 len(ett.variables), len(ett.outputs), ett.coefficients.shape[1])


def _not_built(name: str, issue: str):
    typer.echo(f"ett: error: 'ett {name}' is not built yet ({issue}); nothing was done", err=True)
    raise typer.Exit(4)


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def propagate():
    """[not built yet] Exact moments, probabilities and quantiles of an ETT file."""
    _not_built("propagate", "see the issue '`ett propagate` and `ett validate`'")


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def validate():
    """[not built yet] Monte Carlo check of an ETT file against the full nonlinear system."""
    _not_built("validate", "see the issue '`ett propagate` and `ett validate`'")


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def train():
    """[not built yet] Train the networks of a case (trajectory fitting or behavioural cloning)."""
    _not_built("train", "see the issue '`ett train`, and the Lotka-Volterra case end to end'")


@app.callback()
def _root(version: bool = typer.Option(False, "--version", help="Print the version and exit.", is_eager=True)):
    if version:
        from . import __version__

        typer.echo(f"ett {__version__}")
        raise typer.Exit(0)


def main() -> None:  # console script
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
