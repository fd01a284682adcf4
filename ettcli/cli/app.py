"""The ``ett`` command line. Commands only: parsing, calling the library, printing.

Every domain error becomes one line on stderr and a non-zero exit code (2: bad input,
including a bad flag and an output path that cannot be written; 3: numerical failure;
4: not implemented yet; 74: an output could not be written, e.g. the disk is full;
130: interrupted; 141: stdout was closed by its reader, as for a process killed by SIGPIPE);
see :mod:`ettcli.errors`. Flag errors are one line too (no usage box).
"""

from __future__ import annotations

import functools
import io
import logging
import os
import sys
from pathlib import Path
from typing import Optional

import typer
from typer._click import exceptions as _click_exc
from typer.core import TyperGroup

from ..errors import EttError
from ..io.config import MAX_SAMPLES, MAX_SEED


def _flag_of(param) -> str:
    """The name a user knows a parameter by: its long option, or an argument's metavar."""
    opts = list(getattr(param, "opts", []) or [])
    if getattr(param, "param_type_name", "") == "argument":
        return param.metavar or param.name.upper()
    longs = [o for o in opts if o.startswith("--")]
    return (longs or opts or [param.name])[0]


def _given_value(param, args) -> str | None:
    """The text given on the command line for option ``param`` (for echoing it back)."""
    opts = list(getattr(param, "opts", []) or [])
    for i, a in enumerate(args):
        for o in opts:
            if a == o and i + 1 < len(args):
                return args[i + 1]
            if a.startswith(o + "="):
                return a[len(o) + 1:]
    return None


def usage_error_line(exc, args) -> str:
    """A click usage error as one line: ``ett: error: FLAG: what was wrong; the fix``."""
    ctx = getattr(exc, "ctx", None)
    cmd = ctx.command_path if ctx is not None else "ett"
    if ctx is None:  # an option's missing value: name the command from the arguments
        cmd = next((f"ett {a}" for a in args if a in app_commands()), "ett")
    see = f"see '{cmd} --help'"
    msg = " ".join(str(exc.message).split())
    if isinstance(exc, _click_exc.MissingParameter) and exc.param is not None:
        kind = "argument" if exc.param.param_type_name == "argument" else "option"
        text = f"{_flag_of(exc.param)}: missing {kind}; {cmd} needs it ({see})"
    elif isinstance(exc, _click_exc.BadParameter) and exc.param is not None:
        value = _given_value(exc.param, args)
        got = f"got {value!r}: " if value is not None else ""
        text = f"{_flag_of(exc.param)}: {got}{msg.rstrip('.')}; {see}"
    elif isinstance(exc, _click_exc.NoSuchOption):
        maybe = f" (did you mean {', '.join(sorted(exc.possibilities))}?)" if exc.possibilities else ""
        text = f"{exc.option_name}: no such option of '{cmd}'{maybe}; {see}"
    elif isinstance(exc, _click_exc.BadOptionUsage):
        text = f"{exc.option_name}: {msg.rstrip('.')}; {see}"
    elif msg.startswith("No such command"):
        names = ", ".join(sorted(ctx.command.commands)) if ctx is not None else ""
        text = f"{msg.rstrip('.')}; the commands are {names} ({see})"
    else:
        text = f"{msg.rstrip('.')}; {see}"
    return "ett: error: " + " ".join(text.split())


def app_commands() -> list[str]:
    """The names of ett's commands."""
    return [c.name or c.callback.__name__ for c in app.registered_commands]


class EttGroup(TyperGroup):
    """The ``ett`` group: click's usage errors (a bad flag value, an unknown option, a missing
    argument) become one ``ett: error:`` line and exit 2 instead of a multi-line box."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        argv = list(sys.argv[1:] if args is None else args)
        try:
            rv = super().main(argv, prog_name, complete_var, standalone_mode=False, **extra)
        except _click_exc.NoArgsIsHelpError as exc:  # bare `ett`: the help (rich prints it while formatting)
            if exc.format_message().strip():
                exc.show()
            sys.exit(exc.exit_code)
        except _click_exc.UsageError as exc:
            print(usage_error_line(exc, argv), file=sys.stderr)
            sys.exit(2)
        except _click_exc.ClickException as exc:
            print("ett: error: " + " ".join(exc.format_message().split()), file=sys.stderr)
            sys.exit(exc.exit_code)
        except typer.Abort:
            print("ett: aborted", file=sys.stderr)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    name="ett",
    cls=EttGroup,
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
        from .. import atomic as _atomic

        _atomic.begin()
        try:
            return fn(*args, **kwargs)
        except EttError as exc:
            from .inputs import error_line

            typer.echo(f"ett: error: {error_line(exc)}", err=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            done = _atomic.written()
            typer.echo("ett: interrupted; " + (f"these outputs were written before it, complete: "
                                               f"{', '.join(map(str, done))}; nothing else was written" if done
                                               else "no output was written"), err=True)
            raise typer.Exit(130) from None
        except (typer.Exit, typer.Abort):
            raise
        except BrokenPipeError:  # the reader of stdout went away (`ett ... | head`): stop quietly
            _silence_stdout()
            raise typer.Exit(141) from None
        except MemoryError as exc:
            typer.echo(f"ett: error: out of memory {_memory_fix(exc, fn.__name__)}", err=True)
            raise typer.Exit(3) from None
        except Exception as exc:  # a bug, not a user error: one line, traceback on request
            if os.environ.get("ETT_DEBUG"):
                raise
            typer.echo(f"ett: internal error: {type(exc).__name__}: {' '.join(str(exc).split())} "
                       "(a bug in ett; rerun with ETT_DEBUG=1 for the traceback and report it)", err=True)
            raise typer.Exit(70) from None
        finally:
            _atomic.end()  # the library (and a test calling the CLI in-process) tracks no inputs

    return wrapper


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush cannot fail again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):  # not a real file (tests)
        pass


#: Where a MemoryError was raised -> what to lower. The frames of the traceback decide
#: (first match in this order), so the fix names the setting that sized the allocation.
_MEMORY_CAUSES = (
    (("ettcli.uncertainty.moments.", "ettcli.uncertainty.trust."),
     "while computing the exact moments; {maxm}expand at a lower order or in fewer variables"),
    (("ettcli.montecarlo.simulate.", "ettcli.uncertainty.distributions.", "ettcli.uncertainty.statistics.", "ettcli.uncertainty.propagate.sample_outputs",
      "ettcli.uncertainty.propagate.summarize_samples", "ettcli.montecarlo.validate.validate", "ettcli.montecarlo.validate.simulate_segmented"),
     "while sampling; lower --samples (default: settings.{cmd}.samples)"),
    (("ettcli.io.points.",), "while evaluating the points; split POINTS into smaller files"),
    (("ettcli.engine.expansion", "ettcli.engine.jets.", "ettcli.algebra.polynomial.", "ettcli.engine.segments.", "ettcli.engine.integrators.",
      "ettcli.model.system."), "while expanding; lower expansion.order (or --order) or the number of expansion.variables"),
    (("ettcli.training.train", "ettcli.training.cloning.", "ettcli.training.sensitivities."),
     "while training; use fewer training data or a smaller network"),
)


def _memory_fix(exc: BaseException, command: str) -> str:
    """Which stage ran out of memory, and the fix that fits it."""
    import traceback

    frames = [f"{f.f_globals.get('__name__', '')}.{getattr(f.f_code, 'co_qualname', f.f_code.co_name)}"
              for f, _ in traceback.walk_tb(exc.__traceback__)]
    for prefixes, fix in _MEMORY_CAUSES:
        if any(fr.startswith(prefixes) for fr in frames):
            return fix.format(cmd=command, maxm="lower --max-moment, or " if command == "propagate" else "")
    return f"in 'ett {command}'; free memory or make the problem smaller"


def _setup(quiet: bool, verbose: bool = False):
    from ..progress import Reporter, setup_logging

    setup_logging(quiet=quiet, verbose=verbose)
    from .inputs import FlagNames

    for h in logging.getLogger("ett").handlers:  # the library's neutral option names as this CLI's flags
        h.addFilter(FlagNames())
    return Reporter(enabled=not quiet)


def _cache(case, cache_dir: Optional[Path], no_cache: bool):
    from ..engine.cache import IntegratorCache

    # the directory comes from the flag or the environment only, never from the case (see _cache)
    return IntegratorCache(cache_dir, enabled=case.settings.cache.enabled and not no_cache)


QUIET = typer.Option(False, "--quiet", "-q", help="Only warnings and errors on stderr; no progress.")
FORCE = typer.Option(False, "--force", "-f", help="Overwrite an existing output file.")
CACHE_DIR = typer.Option(None, "--cache-dir", help="Integrator cache directory (default: $ETT_CACHE_DIR, "
                                                   "else $XDG_CACHE_HOME/ett, else ~/.cache/ett).")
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
    split: Optional[float] = typer.Option(None, "--split", help="Split the uncertainty into boxes until each box's "
                                                                "estimated truncation error is below TOL (x each "
                                                                "output's std; settings.splitting); writes a "
                                                                "piecewise map (format version 2).", metavar="TOL"),
    no_split: bool = typer.Option(False, "--no-split", help="A single map even if settings.splitting.tolerance is set."),
):
    """Compute the ETTs (or STTs, for a fixed final time) of CASE and write an ETT file."""
    reporter = _setup(quiet)
    from ..atomic import declare, note_input
    from ..errors import InputError
    from ..io.case import load_case, override_weights
    from ..io.case_system import build_system
    from ..io.ettfile import ett_bytes, write_ett

    if formulation not in ("taylor", "rescaled"):
        raise InputError("--formulation", f"got {formulation!r}; use 'taylor' or 'rescaled'")
    if split is not None and not (split > 0 and split < float("inf")):
        raise InputError("--split", f"got {split!r}; give a positive finite tolerance, e.g. --split 0.01")
    if split is not None and no_split:
        raise InputError("--no-split", "contradicts --split; give one of them")
    note_input(case_file, "the case file")  # read below: refused as the output before any work
    if output != "-":
        from .inputs import check_hdf5_output

        declare(Path(output), force, "--output")
        check_hdf5_output(output, "--output")
    elif _stdout_is_terminal():
        raise InputError("--output", "'-' writes the binary ETT file to stdout, which is a terminal; pipe it "
                                     "(ett expand CASE -o - | ett propagate -) or give a file name")
    case = load_case(case_file)
    override_weights(case, weights)
    if order is not None:
        case.model.expansion.order = order
    with reporter.stage("loading the case and building the system"):
        system = build_system(case)
    cache = _cache(case, cache_dir, no_cache)
    splitting = not no_split and (split is not None or case.settings.splitting.tolerance is not None)
    if splitting:
        if formulation != "taylor":
            raise InputError("--formulation", "'rescaled' does not split; use 'taylor' with --split")
        if order is not None and order < 2:  # the flag's value, not the file's (splitting refuses order 1)
            raise InputError("--order", f"got {order}; splitting decides each box by its error estimate, which "
                                        "compares the sizes of the map's orders and needs order >= 2; give "
                                        "--order 2 or more, or --no-split")
        from ..splitting.split import split_expand
        # its own bar (sub-domain expansions), so no stage spinner around it (one live display)
        ett = split_expand(system, cache, progress=reporter, tolerance=split,
                           where="--split" if split is not None else case.at("settings.splitting.tolerance"))
    elif formulation == "taylor":
        from ..api import expand as run
        ett = run(system, cache, progress=reporter)
    else:
        if not case.model.is_event or system.problem.segmented is not None:
            raise InputError("--formulation", "'rescaled' applies to single-event cases only (no controls or "
                                              "boundary conditions); use 'taylor'")
        from ..engine.rescaled import expand_rescaled
        with reporter.stage("expanding (rescaled-time formulation)"):
            ett = expand_rescaled(system, cache)
    if output == "-":
        _write_stdout(ett_bytes(ett, {"case/yaml": case.text}))
    else:
        write_ett(ett, output, force=force, extra={"case/yaml": case.text})
    if output != "-" and splitting:
        log.info("wrote %s (piecewise %s map, %d boxes, order %d)", output, ett.kind, len(ett.boxes), ett.order)
    elif output != "-":
        log.info("wrote %s (%s map, order %d, %d variables, %d outputs, %d terms)", output, ett.kind, ett.order,
                 len(ett.variables), len(ett.outputs), ett.coefficients.shape[1])


def _file_settings(ett):
    """Settings for a command that reads an ETT file: defaults, then the embedded case's."""
    import yaml

    from ..errors import FileFormatError
    from ..io.case import DuplicateKey, YamlLimit, merge_settings, safe_load_unique

    over = {}
    text = ett.attrs.get("_extra", {}).get("case/yaml")
    if isinstance(text, str) and text:
        try:
            data = safe_load_unique(text)
            over = data.get("settings", {}) if isinstance(data, dict) else {}
        except (yaml.YAMLError, DuplicateKey):
            over = {}
        except YamlLimit as exc:
            raise FileFormatError(f"the ETT file's embedded case (/case/yaml) is not accepted: {exc}") from None
    if not isinstance(over, dict):  # provenance, not input: a malformed embedded case's settings are not used
        log.warning("the ETT file's embedded case (/case/yaml) has settings that are not a mapping (%s); using the "
                    "defaults", type(over).__name__)
        over = {}
    if isinstance(over.get("cache"), dict):  # files from older ett: unused here, and
        over = {**over, "cache": {k: v for k, v in over["cache"].items() if k != "directory"}}  # no longer a setting
    return merge_settings(over, "/case/yaml: settings")


def _emit(result: dict, json_out: bool, json_file: Optional[Path], table) -> str:
    """Write the JSON results to ``--json-file`` (declared beforehand; inside a transaction it
    is committed with the other outputs) and return the text for stdout: the table, or JSON."""
    from ..jsonout import dumps

    text = dumps(result) if json_out or json_file is not None else None
    if json_file is not None:
        from ..atomic import write_bytes_atomic

        write_bytes_atomic(Path(json_file), (text + "\n").encode(), force=True)
    return text if json_out else table(result)


def _stdout_is_terminal() -> bool:
    try:
        return os.isatty(sys.stdout.fileno())
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):  # not a real file (tests)
        return False


def _write_stdout(data) -> None:
    """Results to stdout (text gets a newline), all of them (:func:`ettcli.atomic.write_stdout`).
    A reader that closed the pipe early raises BrokenPipeError, which the boundary turns into a
    quiet exit."""
    from ..atomic import write_stdout

    if isinstance(data, str):
        sys.stdout.flush()  # what the text layer holds goes first
        data = (data + "\n").encode(getattr(sys.stdout, "encoding", None) or "utf-8", errors="replace")
    write_stdout(data)


PROB = typer.Option(None, "--prob", help="Probability of a condition on the outputs, e.g. "
                                         "'sqrt(vx**2+vy**2) < 0.23'; nominal values as nominal.<output>. Repeatable.")
QUANT = typer.Option(None, "--quantiles", help="Quantiles of an expression of the outputs, e.g. "
                                               "'sqrt((x-nominal.x)**2+(y-nominal.y)**2)'. Repeatable.")
LEVELS = typer.Option(None, "--levels", help="Quantile levels, comma-separated (default 0.1,0.5,0.9).")
UNC = typer.Option(None, "--uncertainty", "-u", help="YAML file mapping variables to distributions (default: the "
                                                     "file's /uncertainty).")
SEED = typer.Option(None, "--seed", min=0, max=MAX_SEED, help="Seed of the random draws (default: settings.seed).")
JSON = typer.Option(False, "--json", help="Print the results as JSON.")
JSON_FILE = typer.Option(None, "--json-file", help="Also write the JSON results to this file (the table still "
                                                   "goes to stdout); an existing file needs --force.")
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
    samples: Optional[int] = typer.Option(None, "--samples", min=1, max=MAX_SAMPLES,
                                          help="Samples of the polynomial for --prob/--quantiles (default "
                                               "1000000)."),
    seed: Optional[int] = SEED,
    at: Optional[list[str]] = AT,
    json_out: bool = JSON,
    json_file: Optional[Path] = JSON_FILE,
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite an existing --json-file."),
    quiet: bool = QUIET,
):
    """Exact moments of the outputs of an ETT file, probabilities and quantiles, and a trust report (the
    estimated truncation error of the map; what it means and when it fails: docs/trust.md)."""
    reporter = _setup(quiet)
    from ..atomic import declare, note_input, transaction
    from ..io.ettfile import read_ett
    from ..uncertainty.propagate import propagate as run
    from .inputs import load_uncertainty, parse_at, parse_levels
    from .report import propagate_table

    if file != "-":
        note_input(Path(file), "the ETT file")  # read below: refused as an output before any work
    if uncertainty is not None:
        note_input(Path(uncertainty), "the --uncertainty file")
    if json_file is not None:
        declare(json_file, force, "--json-file")
    ett = read_ett(file, where="stdin" if file == "-" else file, piecewise=True)
    if getattr(ett, "piecewise", False):  # a split map: moments summed over its boxes
        from ..splitting.commands import propagate_piecewise as run
    settings = _file_settings(ett)
    unc, where = load_uncertainty(ett, None if uncertainty is None else str(uncertainty),
                                  "stdin" if file == "-" else str(file))
    result = run(ett, unc, where, max_moment=max_moment or settings.propagate.max_moment, probs=prob or [],
                 quants=quantiles or [], levels=parse_levels(levels), samples=samples or settings.propagate.samples,
                 seed=settings.seed if seed is None else seed, trust_warn=settings.propagate.trust_warn,
                 progress=reporter, at=parse_at(at, list(ett.variables)),
                 samples_where="samples" if samples else f"{'stdin' if file == '-' else file}: /case "
                                                         "settings.propagate.samples")
    result["file"] = file
    from ..montecarlo.validate import provenance

    result["provenance"] = provenance(None, ett, file)
    with transaction():
        text = _emit(result, json_out, json_file, lambda r: propagate_table(r, file))
    _write_stdout(text)


@app.command()
@_boundary
def validate(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file the ETT file was expanded from."),
    file: str = typer.Argument(..., metavar="FILE", help="ETT file, or '-' for stdin."),
    uncertainty: Optional[Path] = UNC,
    samples: Optional[int] = typer.Option(None, "--samples", "-n", min=2, max=MAX_SAMPLES,
                                          help="Monte Carlo samples (default: settings.validate.samples)."),
    seed: Optional[int] = SEED,
    prob: Optional[list[str]] = PROB,
    quantiles: Optional[list[str]] = QUANT,
    levels: Optional[str] = LEVELS,
    plots: Optional[Path] = typer.Option(None, "--plots", help="Directory for PNG figures."),
    save_samples: Optional[Path] = typer.Option(None, "--save-samples", help="Write the samples (inputs, Monte Carlo "
                                                                             "and ETT outputs) to this HDF5 file."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="Threads (default: the case's "
                                                                        "settings.validate.threads, else all cores; "
                                                                        "with --workers: threads per worker, "
                                                                        "default 1)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Run the Monte Carlo on the Dask cluster of "
                                                                      "this scheduler, e.g. tcp://HOST:8786 (needs "
                                                                      "pip install 'ettcli\\[dask]')."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Run the Monte Carlo on a Dask "
                                                                         "LocalCluster of N processes on 127.0.0.1 "
                                                                         "(default: settings.executor.workers)."),
    at: Optional[list[str]] = AT,
    json_out: bool = JSON,
    json_file: Optional[Path] = JSON_FILE,
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite existing outputs (plots, --save-samples, "
                                                             "--json-file)."),
    weights: Optional[list[str]] = WEIGHTS,
    cache_dir: Optional[Path] = CACHE_DIR,
    no_cache: bool = NO_CACHE,
    quiet: bool = QUIET,
):
    """Check an ETT file against Monte Carlo runs of the full nonlinear system.

    Every output (plots, --save-samples, --json-file) is checked before the Monte Carlo
    starts and written at the end, all together: an error or Ctrl-C leaves none of them."""
    reporter = _setup(quiet)
    from ..atomic import declare, declare_dir, transaction
    from ..io.case import load_case, override_weights
    from ..io.case_system import build_system
    from ..io.ettfile import read_ett
    from ..montecarlo.validate import check_compatible, check_same_system, provenance
    from ..montecarlo.validate import validate as run
    from .inputs import check_hdf5_output, load_uncertainty, parse_at, parse_levels
    from .report import validate_table

    _check_argument_order(case_file, file)
    case = load_case(case_file)
    override_weights(case, weights)
    ett = read_ett(file, where="stdin" if file == "-" else file, piecewise=True)
    check_compatible(case, ett, "stdin" if file == "-" else file)
    piecewise = getattr(ett, "piecewise", False)
    if piecewise:  # a split map (ett expand --split): routed box by box, its own figures
        from ..splitting.commands import PIECEWISE_PLOTS
        from ..splitting.commands import validate_piecewise as run
    if save_samples is not None:
        declare(save_samples, force, "--save-samples")
        check_hdf5_output(save_samples, "--save-samples")
    if json_file is not None:
        declare(json_file, force, "--json-file")
    if plots is not None:
        declare_dir(plots, PIECEWISE_PLOTS if piecewise else ("histograms.png", "event_states.png",
                                                             "error_vs_distance.png", "trajectory.png",
                                                             "event_time.png"), force, "--plots")
    unc, where = load_uncertainty(ett, None if uncertainty is None else str(uncertainty),
                                  "stdin" if file == "-" else str(file))
    s = case.settings
    with reporter.stage("loading the case and building the system"):
        system = build_system(case)
    check_same_system(system, ett, "stdin" if file == "-" else file, case)
    executor = _validate_executor(case, scheduler, workers, threads)  # before the work: a missing extra says so
    with executor, transaction():
        result = run(system, ett, unc, where, samples=samples or s.validate_.samples,
                     seed=s.seed if seed is None else seed, probs=prob or [], quants=quantiles or [],
                     levels=parse_levels(levels), cache=_cache(case, cache_dir, no_cache),
                     batch=s.validate_.batch_size, threads=threads or s.validate_.threads, progress=reporter,
                     plots_dir=plots, force=force, plot_axes=s.validate_.plot_axes,
                     at=parse_at(at, list(ett.variables)), samples_out=save_samples, executor=executor,
                     samples_where="samples" if samples else case.at("settings.validate.samples"))
        result["file"] = file
        result["provenance"] = provenance(case, ett, file)
        text = _emit(result, json_out, json_file, validate_table)
    _write_stdout(text)
    from ..montecarlo.validate import check_misses

    # the results are printed and written; too many misses then fail the command (exit 3)
    check_misses(result, s.validate_.max_miss_fraction, case.at("settings.validate.max_miss_fraction"), ett.kind)


def _validate_executor(case, scheduler: Optional[str], workers: Optional[int], threads: Optional[int]):
    """The executor of validate's Monte Carlo: --scheduler, --workers, settings.executor.workers,
    else local threads; started before the work, so that a missing extra or an unreachable
    scheduler is said at once."""
    from ..errors import InputError
    from ..montecarlo.executor import make_executor

    where = "--workers"
    if workers is None and scheduler is None and case.settings.executor.workers is not None:
        workers, where = case.settings.executor.workers, case.at("settings.executor.workers")
    c = case.model
    if (scheduler is not None or workers is not None) and (c.controls or c.boundary_conditions is not None):
        raise InputError("--scheduler" if scheduler is not None else where,
                         "a switched or boundary-value case re-solves its boundary-value problem per sample, which "
                         "runs on this process only; drop the option to run it on local threads")
    if scheduler is not None and threads is not None:
        raise InputError("--threads", f"got {threads} with --scheduler: the scheduler's workers have their own "
                                      "threads (dask worker --nthreads); drop --threads")
    if scheduler is not None and case.settings.validate_.threads is not None:
        log.warning("%s = %d does not apply with --scheduler: its workers have their own threads",
                    case.at("settings.validate.threads"), case.settings.validate_.threads)
    if workers is not None and threads is None and case.settings.validate_.threads is not None:
        log.warning("%s = %d does not apply with %s: each worker process runs --threads threads (default 1)",
                    case.at("settings.validate.threads"), case.settings.validate_.threads, where)
    local_threads = threads or case.settings.validate_.threads
    return make_executor(scheduler, workers, threads if workers is not None else local_threads, where)


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _is_hdf5(path) -> bool:
    """Whether ``path`` is a readable file starting with the HDF5 signature."""
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == _HDF5_SIGNATURE
    except OSError:
        return False


def _check_argument_order(case_file: Path, file: str) -> None:
    """``ett validate FILE.h5 CASE.yaml`` (swapped) says so, before either is parsed."""
    from ..errors import InputError

    if not _is_hdf5(case_file):
        return
    if file != "-" and Path(file).suffix.lower() in (".yaml", ".yml") and not _is_hdf5(file):
        raise InputError("CASE", f"{str(case_file)!r} is an HDF5 file and FILE {file!r} a YAML file: the arguments "
                                 f"look swapped; the case comes first: ett validate {file} {case_file}")
    raise InputError("CASE", f"{str(case_file)!r} is an HDF5 file, not a case YAML; give the case first: "
                             "ett validate CASE.yaml FILE.h5")


@app.command()
@_boundary
def train(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file with a training: block."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite the weights, log and figure."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run from its checkpoint."),
    epochs: Optional[int] = typer.Option(None, "--epochs", min=1, help="Override training.epochs."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Write the weights (and log, figure) here "
                                                                       "instead of the case's weights file."),
    init_weights: Optional[Path] = typer.Option(None, "--init-weights", help="closed_loop and dagger modes: start "
                                                                             "from this network instead of the "
                                                                             "block's init_weights."),
    training_file: Optional[Path] = typer.Option(None, "--training", help="Train with the training: block of this "
                                                                          "YAML file instead of the case's (paths in "
                                                                          "it relative to the case)."),
    json_out: bool = JSON,
    cache_dir: Optional[Path] = CACHE_DIR,
    no_cache: bool = NO_CACHE,
    quiet: bool = QUIET,
):
    """Train the case's network (trajectory fitting, behavioural cloning or closed loop) and write its weights."""
    reporter = _setup(quiet)
    from ..io.case import load_case, override_init_weights, override_training, override_weights, training_spec
    from ..training.train import train as run

    case = load_case(case_file)
    if training_file is not None:
        override_training(case, training_file, flag="--training")
    if init_weights is not None:
        override_init_weights(case, init_weights, flag="--init-weights")
    if output is not None:
        net = training_spec(case).network
        if net is None:
            from ..errors import InputError

            raise InputError("--output", "this training fits physical parameters only; there are no weights to write")
        from .inputs import check_hdf5_output

        check_hdf5_output(output, "--output")
        if not resume:
            from ..atomic import declare

            declare(output, force, "--output")
        override_weights(case, [f"{net}={output}"], flag="--output")
    result = run(case, force=force, resume=resume, progress=reporter, cache=_cache(case, cache_dir, no_cache),
                 epochs=epochs)
    _write_stdout(_emit(result, json_out, None, _train_table))


@app.command()
@_boundary
def info(
    file: str = typer.Argument(..., metavar="FILE", help="ETT file, or '-' for stdin."),
    json_out: bool = JSON,
    quiet: bool = QUIET,
):
    """Print an ETT file's metadata: kind, order, variables, outputs, nominal values, provenance."""
    from ..io.ettfile import read_ett
    from ..jsonout import dumps
    from .info import file_info, info_table

    _setup(quiet)
    where = "stdin" if file == "-" else file
    data = file_info(read_ett(file, where=where), where)
    _write_stdout(dumps(data) if json_out else info_table(data))


@app.command(name="eval")
@_boundary
def eval_(
    file: str = typer.Argument(..., metavar="FILE", help="ETT file, or '-' for stdin."),
    points: str = typer.Argument(..., metavar="POINTS", help="Deviation points: .csv (header = variable names), "
                                                             ".npy (2-D, columns in the file's variable order) or "
                                                             ".h5 (dataset 'points')."),
    output: str = typer.Option(..., "--output", "-o", help="Where the outputs go: .csv, .npy or .h5, or '-' for "
                                                          "CSV on stdout."),
    force: bool = FORCE,
    quiet: bool = QUIET,
):
    """Evaluate the map at deviation points from a file and write the outputs (same formats)."""
    from ..atomic import declare, note_input, transaction
    from ..io.ettfile import read_ett
    from ..io.points import evaluate_points, output_format, read_points, values_bytes, write_values

    _setup(quiet)
    fmt = output_format(output)
    for path, what in ((file, "the ETT file"), (points, "the POINTS file")):
        if path != "-":
            note_input(Path(path), what)  # read below: refused as the output before any work
    if output != "-":
        declare(Path(output), force, "--output")
    ett = read_ett(file, where="stdin" if file == "-" else file)
    pts = read_points(points, list(ett.variables))
    values = evaluate_points(ett, pts, f"POINTS {points}")
    data = values_bytes(fmt, ett, pts, values)
    if output == "-":
        _write_stdout(data)
        return
    with transaction():
        write_values(Path(output), data, force)


def _train_table(result: dict) -> str:
    lines = [f"trained ({result['mode']}{', ' + result['gradient'] + ' gradients' if 'gradient' in result else ''}) "
             f"for {result['epochs']} epochs in {result['seconds']:.2f} s, seed {result['seed']}",
             f"final loss {result['final_loss']:.6g}" + (f", validation {result['final_validation_loss']:.6g}"
                                                          if result.get("validation_pairs") or
                                                          result.get("validation_samples") else "")]
    for k, v in result.get("parameters", {}).items():
        lines.append(f"fitted parameter {k} = {v:.17g}")
    if result.get("kept_monitor"):  # closed-loop mode: the network kept, by its monitor flights
        m = result["kept_monitor"]
        lines.append(f"kept the network of step {result['kept_step']}: monitor flights {m['flights']}, missed "
                     f"{m['missed']}, success {m['success']:.4g}, mean terminal loss {m['terminal_loss']:.6g}")
    for k in ("weights", "log", "figure", "summary"):
        if result.get(k):
            lines.append(f"{k}: {result[k]}")
    return "\n".join(lines)


@app.command()
@_boundary
def generate(
    case_file: Path = typer.Argument(..., metavar="CASE", help="Case YAML file with a training.data.generator block."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="HDF5 file to write (default: the case's "
                                                                       "training.data.file)."),
    trajectories: Optional[int] = typer.Option(None, "--trajectories", "-n",
                                               help="Override the generator's trajectories (kind: collocation), "
                                                    "arcs (bgoe) or points (surface_distance, function)."),
    seed: Optional[int] = SEED,
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="BGOE: threads (default: all cores with "
                                                                        "batch 1; one otherwise, since heyoka's "
                                                                        "batch step holds Python's lock)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Solve on the Dask cluster of this scheduler, "
                                                                      "e.g. tcp://HOST:8786 (collocation, BGOE; "
                                                                      "needs pip install 'ettcli\\[dask]')."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Solve on a Dask LocalCluster of N "
                                                                         "processes on 127.0.0.1 (collocation: the "
                                                                         "only way to solve in parallel; BGOE)."),
    force: bool = FORCE,
    json_out: bool = JSON,
    quiet: bool = QUIET,
):
    """Generate cloning data for 'ett train': optimal control (collocation, BGOE) or a sampled target."""
    reporter = _setup(quiet)
    from ..errors import InputError
    from ..generators.dispatch import KINDS, check_generator
    from ..generators.dispatch import generate as run
    from ..io.case import load_case
    from ..io.config import CloningData, validate_model

    case = load_case(case_file)
    training = case.model.training if isinstance(case.model.training, dict) else {}
    data_where = case.at("training.data")
    if not isinstance(training.get("data"), dict) or training["data"].get("generator") is None:
        if isinstance(training.get("data"), dict) and "generate" in training["data"]:
            validate_model(CloningData, training["data"], data_where)  # the rename error
        raise InputError(case.at("training.data.generator"), "missing: 'ett generate' needs a training.data.generator "
                                                             f"block (kind: {', '.join(KINDS)}); see docs/case-format.md")
    block = training["data"]["generator"]
    where = case.at("training.data.generator")
    kind = check_generator(case, block, where)  # before anything is solved or sampled
    if trajectories is not None and trajectories < 1:
        raise InputError("trajectories", f"got {trajectories}; give a positive number")
    if output is None:
        output = case.resolve(validate_model(CloningData, training["data"], data_where).file)
    from ..atomic import declare
    from .inputs import check_hdf5_output

    out = declare(output, force, "--output")  # checked before the work starts
    check_hdf5_output(output, "--output")
    executor = _generate_executor(kind, scheduler, workers, threads)
    try:
        r = run(case, block, out, where, count=trajectories, seed=seed, force=force, progress=reporter,
                network=training.get("network"), executor=executor)
    finally:
        if executor is not None:
            executor.close()
    if kind in ("surface_distance", "function"):
        text = (f"{r['pairs']} points of the target ({r['drawn']} drawn) in {r['seconds']:.1f} s; wrote {r['file']}")
    elif kind == "collocation":
        text = (f"solved {r['solved']} of {r['requested']} problems ({r['failed']} failed and dropped) in "
                f"{r['seconds']:.1f} s ({r['trajectories_per_second']:.2f} per second); wrote {r['file']}")
    else:
        text = (f"{r['pairs']} pairs from {r['arcs']} arcs ({r['rejected']} final conditions rejected) in "
                f"{r['seconds']:.1f} s ({r['pairs_per_second']:.0f} pairs per second); wrote {r['file']}")
    _write_stdout(_emit(r, json_out, None, lambda _: text))


def _generate_executor(kind: str, scheduler: Optional[str], workers: Optional[int], threads: Optional[int]):
    """The executor of ``ett generate``'s solves, refusing options a generator kind cannot use
    (never silently ignored); None: the kind's default."""
    from ..errors import InputError
    from ..montecarlo.executor import make_executor

    parallel = scheduler is not None or workers is not None
    if kind not in ("collocation", "bgoe") and (parallel or threads is not None):
        flag = "--threads" if threads is not None else ("--scheduler" if scheduler is not None else "--workers")
        raise InputError(flag, f"generator kind {kind!r} samples its points in this process; drop {flag} "
                               "(only kind collocation and bgoe run on an executor)")
    if kind == "collocation" and threads is not None:
        raise InputError("--threads", f"got {threads}: CasADi holds Python's lock while IPOPT solves, so threads "
                                      "do not solve collocation problems in parallel; use --workers N (processes)")
    if not parallel and threads is None:
        return None
    return make_executor(scheduler, workers, 1 if kind == "collocation" else threads, "--workers")


def _print_version(value: bool) -> None:
    """``ett --version``: eager, so it works without a command."""
    if value:
        from ..version import __version__

        typer.echo(f"ett {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", help="Print the version and exit.", is_eager=True,
                                       callback=_print_version, expose_value=False)):
    """Event Transition Tensors: high-order polynomial models of neural ODEs at events."""


def main() -> None:  # console script
    from .startup import install

    install()  # heyoka without its sympy import: ~0.4 s off every command's start (startup.py)
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
