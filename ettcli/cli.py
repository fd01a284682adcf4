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
WEIGHTS = typer.Option(None, "--weights", help="NAME=PATH: read network NAME's weights from PATH instead of the "
                                               "case's file. Repeatable.")


@app.command()
@_boundary
def expand(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file."),
    output: str = typer.Option(..., "--output", "-o", help="ETT file to write (HDF5), or '-' for stdout."),
    order: Optional[int] = typer.Option(None, "--order", min=1, max=12, help="Override expansion.order."),
    force: bool = FORCE,
    weights: Optional[list[str]] = WEIGHTS,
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
    from ._case import load_case, override_weights
    from ._errors import InputError
    from ._ettfile import write_ett
    from ._system import build_system

    if formulation not in ("taylor", "rescaled"):
        raise InputError("--formulation", f"got {formulation!r}; use 'taylor' or 'rescaled'")
    if output != "-":
        check_writable(Path(output), force)
    case = load_case(case_file)
    override_weights(case, weights)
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


def _file_settings(ett):
    """Settings for a command that reads an ETT file: defaults, then the embedded case's."""
    import yaml

    from ._case import merge_settings

    over = {}
    text = ett.attrs.get("_extra", {}).get("case/yaml")
    if text:
        try:
            data = yaml.safe_load(text)
            over = data.get("settings", {}) if isinstance(data, dict) else {}
        except yaml.YAMLError:
            over = {}
    return merge_settings(over, "/case/yaml: settings")


def _emit(result: dict, json_out: bool, json_file: Optional[Path], table) -> None:
    """Results to stdout (a table, or JSON with --json) and, with --json-file, to a file."""
    from ._json import dumps

    text = dumps(result) if json_out or json_file is not None else None
    if json_file is not None:
        from ._atomic import write_bytes_atomic

        write_bytes_atomic(Path(json_file), (text + "\n").encode(), force=True)
    typer.echo(text if json_out else table(result))


PROB = typer.Option(None, "--prob", help="Probability of a condition on the outputs, e.g. "
                                         "'sqrt(vx**2+vy**2) < 0.23'; nominal values as nominal.<output>. Repeatable.")
QUANT = typer.Option(None, "--quantiles", help="Quantiles of an expression of the outputs, e.g. "
                                               "'sqrt((x-nominal.x)**2+(y-nominal.y)**2)'. Repeatable.")
LEVELS = typer.Option(None, "--levels", help="Quantile levels, comma-separated (default 0.1,0.5,0.9).")
UNC = typer.Option(None, "--uncertainty", "-u", help="YAML file mapping variables to distributions (default: the "
                                                     "file's /uncertainty).")
SEED = typer.Option(None, "--seed", help="Seed of the random draws (default: settings.seed).")
JSON = typer.Option(False, "--json", help="Print the results as JSON.")
JSON_FILE = typer.Option(None, "--json-file", help="Also write the JSON results to this file (the table still "
                                                   "goes to stdout).")
AT = typer.Option(None, "--at", help="Evaluate at a deviation of the inputs, e.g. 'x=0.05,y=0.08'. Repeatable.")


@app.command()
@_boundary
def propagate(
    file: str = typer.Argument(..., metavar="FILE", help="ETT file, or '-' for stdin."),
    uncertainty: Optional[Path] = UNC,
    max_moment: Optional[int] = typer.Option(None, "--max-moment", min=2, max=8,
                                             help="Raw and central moments up to this order (default 4)."),
    prob: Optional[list[str]] = PROB,
    quantiles: Optional[list[str]] = QUANT,
    levels: Optional[str] = LEVELS,
    samples: Optional[int] = typer.Option(None, "--samples", min=1, help="Samples of the polynomial for "
                                                                        "--prob/--quantiles (default 1e6)."),
    seed: Optional[int] = SEED,
    at: Optional[list[str]] = AT,
    json_out: bool = JSON,
    json_file: Optional[Path] = JSON_FILE,
    quiet: bool = QUIET,
):
    """Exact moments of the outputs of an ETT file, probabilities and quantiles, and a trust report (the
    estimated truncation error of the map; what it means and when it fails: docs/trust.md)."""
    reporter = _setup(quiet)
    from ._ettfile import read_ett
    from ._propagate import load_uncertainty, parse_at, parse_levels
    from ._propagate import propagate as run
    from ._report import propagate_table

    ett = read_ett(file, where="stdin" if file == "-" else file)
    settings = _file_settings(ett)
    unc, where = load_uncertainty(ett, None if uncertainty is None else str(uncertainty))
    result = run(ett, unc, where, max_moment=max_moment or settings.propagate.max_moment, probs=prob or [],
                 quants=quantiles or [], levels=parse_levels(levels), samples=samples or settings.propagate.samples,
                 seed=settings.seed if seed is None else seed, trust_warn=settings.propagate.trust_warn,
                 progress=reporter, at=parse_at(at, list(ett.variables)))
    result["file"] = file
    _emit(result, json_out, json_file, lambda r: propagate_table(r, file))


@app.command()
@_boundary
def validate(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file the ETT file was expanded from."),
    file: str = typer.Argument(..., metavar="FILE", help="ETT file, or '-' for stdin."),
    uncertainty: Optional[Path] = UNC,
    samples: Optional[int] = typer.Option(None, "--samples", "-n", min=1,
                                          help="Monte Carlo samples (default: settings.validate.samples)."),
    seed: Optional[int] = SEED,
    prob: Optional[list[str]] = PROB,
    quantiles: Optional[list[str]] = QUANT,
    levels: Optional[str] = LEVELS,
    plots: Optional[Path] = typer.Option(None, "--plots", help="Directory for PNG figures."),
    save_samples: Optional[Path] = typer.Option(None, "--save-samples", help="Write the samples (inputs, Monte Carlo "
                                                                             "and ETT outputs) to this HDF5 file."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="Threads (default: all cores)."),
    at: Optional[list[str]] = AT,
    json_out: bool = JSON,
    json_file: Optional[Path] = JSON_FILE,
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite existing plot files."),
    weights: Optional[list[str]] = WEIGHTS,
    cache_dir: Optional[Path] = CACHE_DIR,
    no_cache: bool = NO_CACHE,
    quiet: bool = QUIET,
):
    """Check an ETT file against Monte Carlo runs of the full nonlinear system."""
    reporter = _setup(quiet)
    from ._atomic import check_writable
    from ._case import load_case, override_weights
    from ._ettfile import read_ett
    from ._propagate import load_uncertainty, parse_at, parse_levels
    from ._report import validate_table
    from ._system import build_system
    from ._validate import check_compatible
    from ._validate import validate as run

    case = load_case(case_file)
    override_weights(case, weights)
    ett = read_ett(file, where="stdin" if file == "-" else file)
    check_compatible(case, ett, "stdin" if file == "-" else file)
    if save_samples is not None:
        check_writable(save_samples, force)
    if plots is not None:
        for name in ("histograms.png", "event_states.png", "error_vs_distance.png", "trajectory.png",
                     "event_time.png"):
            check_writable(plots / name, force)
    unc, where = load_uncertainty(ett, None if uncertainty is None else str(uncertainty))
    s = case.settings
    with reporter.stage("loading the case and building the system"):
        system = build_system(case)
    result = run(system, ett, unc, where, samples=samples or s.validate_.samples,
                 seed=s.seed if seed is None else seed, probs=prob or [], quants=quantiles or [],
                 levels=parse_levels(levels), cache=_cache(case, cache_dir, no_cache), batch=s.validate_.batch_size,
                 threads=threads or s.validate_.threads, progress=reporter, plots_dir=plots, force=force,
                 plot_axes=s.validate_.plot_axes, at=parse_at(at, list(ett.variables)), samples_out=save_samples)
    result["file"] = file
    _emit(result, json_out, json_file, validate_table)
    from ._validate import check_misses

    check_misses(result, s.validate_.max_miss_fraction, case.at("settings.validate.max_miss_fraction"), ett.kind)


@app.command()
@_boundary
def train(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file with a training: block."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite the weights, log and figure."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run from its checkpoint."),
    epochs: Optional[int] = typer.Option(None, "--epochs", min=1, help="Override training.epochs."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Write the weights (and log, figure) here "
                                                                       "instead of the case's weights file."),
    json_out: bool = JSON,
    cache_dir: Optional[Path] = CACHE_DIR,
    no_cache: bool = NO_CACHE,
    quiet: bool = QUIET,
):
    """Train the case's network (trajectory fitting or behavioural cloning) and write its weights."""
    reporter = _setup(quiet)
    from ._case import load_case, override_weights, training_spec
    from ._train import train as run

    case = load_case(case_file)
    if output is not None:
        net = training_spec(case).network
        if net is None:
            from ._errors import InputError

            raise InputError("--output", "this training fits physical parameters only; there are no weights to write")
        override_weights(case, [f"{net}={output}"], flag="--output")
    result = run(case, force=force, resume=resume, progress=reporter, cache=_cache(case, cache_dir, no_cache),
                 epochs=epochs)
    _emit(result, json_out, None, _train_table)


def _train_table(result: dict) -> str:
    lines = [f"trained ({result['mode']}{', ' + result['gradient'] + ' gradients' if 'gradient' in result else ''}) "
             f"for {result['epochs']} epochs in {result['seconds']:.2f} s, seed {result['seed']}",
             f"final loss {result['final_loss']:.6g}" + (f", validation {result['final_validation_loss']:.6g}"
                                                          if result.get("validation_pairs") or
                                                          result.get("validation_samples") else "")]
    for k, v in result.get("parameters", {}).items():
        lines.append(f"fitted parameter {k} = {v:.17g}")
    for k in ("weights", "log", "figure", "summary"):
        if result.get(k):
            lines.append(f"{k}: {result[k]}")
    return "\n".join(lines)


@app.command()
@_boundary
def generate(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file with a training.data.generate block."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="HDF5 file to write (default: the case's "
                                                                       "training.data.file)."),
    trajectories: Optional[int] = typer.Option(None, "--trajectories", "-n",
                                               help="Override training.data.generate.trajectories."),
    seed: Optional[int] = SEED,
    force: bool = FORCE,
    json_out: bool = JSON,
    quiet: bool = QUIET,
):
    """Generate optimal trajectories (Hermite-Simpson collocation, IPOPT) as cloning data for 'ett train'."""
    reporter = _setup(quiet)
    from ._case import load_case
    from ._collocation import collocation_spec, generate as run, load_casadi

    case = load_case(case_file)
    collocation_spec(case)
    load_casadi(case.at("training.data.generate"))
    if output is None:
        from ._config import CloningData, validate_model

        output = case.resolve(validate_model(CloningData, case.model.training["data"], case.at("training.data")).file)
    out = output
    res = run(case, out, trajectories=trajectories, seed=seed, force=force, progress=reporter)
    n = len(res.solutions) + len(res.failures)
    result = {"file": str(res.path), "requested": n, "solved": len(res.solutions), "failed": len(res.failures),
              "failure_reasons": sorted({f.reason for f in res.failures}), "seconds": res.seconds,
              "trajectories_per_second": res.rate}
    _emit(result, json_out, None, lambda r: (f"solved {r['solved']} of {r['requested']} problems "
                                             f"({r['failed']} failed and dropped) in {r['seconds']:.1f} s "
                                             f"({r['trajectories_per_second']:.2f} per second); wrote {r['file']}"))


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
