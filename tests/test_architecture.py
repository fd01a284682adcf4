"""The layering of ettcli, checked statically (ast) and by importing every module alone.

The folders read as the pipeline (docs/architecture.md): algebra -> model (the problem and its
ODE system) -> engine (problem -> map) -> uncertainty (statistics of a map) -> io (case files,
ETT files) -> montecarlo (the reference) and generators (training data) -> training -> splitting -> api
-> cli. Every import points down (or within its layer): that is checked here for every import
of every module, including the imports inside functions.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ettcli"


def _dotted(path: Path) -> str:
    """``engine/jets.py`` -> ``engine.jets``; a package's ``__init__.py`` -> ``engine.__init__``."""
    return ".".join(path.relative_to(PKG).with_suffix("").parts)


MODULES = sorted(_dotted(p) for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)

#: layer of each module, by its folder (top-level modules by name); an import may only point to
#: a module of the same or a lower layer. ``splitting.piecewise`` (boxes and their exact moments)
#: is plain statistics of maps, read by the ETT file reader: it sits with uncertainty.
LAYERS = [
    ("base", ["errors", "version", "progress", "atomic", "hdf5_safety", "jsonout", "figures", "workers", "memory",
              "torch_kernels"]),
    ("algebra", ["algebra"]),
    ("model", ["model"]),
    ("engine", ["engine"]),
    ("uncertainty", ["uncertainty", "splitting.piecewise"]),
    ("io", ["io"]),
    ("montecarlo / generators", ["montecarlo", "generators"]),
    ("training", ["training"]),
    ("splitting", ["splitting"]),
    ("api", ["api", "__init__"]),
    ("cli", ["cli", "__main__"]),
]


def layer_of(module: str) -> int:
    """Index in LAYERS of ``module`` (the longest matching prefix wins)."""
    best, rank = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, rank = len(p), i
    if rank is None:
        raise AssertionError(f"module {module} has no layer: add its folder to LAYERS (and docs/architecture.md)")
    return rank


#: modules that take plain objects: they must not reach the case loader, the CLI or YAML
ENGINE = [m for m in MODULES if layer_of(m) <= layer_of("uncertainty.trust") or m.split(".")[0] == "montecarlo"
          and m != "montecarlo.validate"]
#: what the engine must not import, directly or through another module
FORBIDDEN = {"io.case", "io.config", "io.case_system", "cli.app", "api", "yaml", "pydantic", "typer"}


def _resolve(module: str, level: int, name: str | None, alias: str | None) -> str:
    """The module a relative import names: ``from ..engine import jets`` in ``io.ettfile``
    -> ``engine.jets``; a name that is not a module resolves to its package's ``__init__``."""
    parts = module.split(".")[:-1]  # the package the module is in
    if level > 1:
        parts = parts[:len(parts) - (level - 1)]
    base = parts + (name.split(".") if name else [])
    if alias is not None and ".".join(base + [alias]) in MODULES:
        return ".".join(base + [alias])
    if ".".join(base) in MODULES:
        return ".".join(base)
    return ".".join(base + ["__init__"]) if base else "__init__"


def _imports(module: str) -> dict[str, int]:
    """``{imported module: line}`` of every import in ``module`` (module level and inside
    functions; ``if TYPE_CHECKING:`` blocks excluded: they do not run). ettcli modules are named
    by their dotted path under ettcli (``engine.jets``), third-party ones by their top-level
    package (``yaml``)."""
    tree = ast.parse((PKG / (module.replace(".", "/") + ".py")).read_text())
    typing_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            typing_only.update(id(n) for n in ast.walk(node))
    out: dict[str, int] = {}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level >= 1:
                for a in node.names:
                    out.setdefault(_resolve(module, node.level, node.module, a.name), node.lineno)
            elif node.module and node.module.split(".")[0] == "ettcli":
                sub = node.module.split(".")[1:]
                for a in node.names:
                    target = ".".join(sub + [a.name]) if ".".join(sub + [a.name]) in MODULES else (
                        ".".join(sub) if sub else "__init__")
                    out.setdefault(target, node.lineno)
            elif node.module:
                out.setdefault(node.module.split(".")[0], node.lineno)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "ettcli":
                    out.setdefault(".".join(a.name.split(".")[1:]) or "__init__", node.lineno)
                else:
                    out.setdefault(a.name.split(".")[0], node.lineno)
    return out


GRAPH = {m: _imports(m) for m in MODULES}


def _reach(start: str) -> dict[str, str]:
    """Every name ``start`` imports transitively, with the chain that reaches it."""
    seen: dict[str, str] = {}
    stack = [(start, start)]
    while stack:
        m, chain = stack.pop()
        for dep in GRAPH.get(m, {}):
            if dep not in seen:
                seen[dep] = f"{chain} -> {dep}"
                if dep in GRAPH:
                    stack.append((dep, seen[dep]))
    return seen  # contains start itself when start is on a cycle


def test_every_module_has_a_layer():
    """A new module or folder must be placed in a layer (and so in docs/architecture.md)."""
    for m in MODULES:
        layer_of(m)
    assert "engine.jets" in ENGINE and "algebra.map_inversion" in ENGINE and "montecarlo.simulate" in ENGINE
    assert "io.case" not in ENGINE and "montecarlo.validate" not in ENGINE


def test_the_resolver_reads_relative_imports():
    """The static graph resolves the import forms the package uses (so the checks below can fail)."""
    assert _resolve("io.ettfile", 2, "engine.ettmap", "EttMap") == "engine.ettmap"
    assert _resolve("io.ettfile", 2, None, "figures") == "figures"
    assert _resolve("splitting.split", 1, "piecewise", "Box") == "splitting.piecewise"
    assert _resolve("__init__", 1, "api", "expand") == "api"
    assert "engine.ettmap" in GRAPH["io.ettfile"] and "errors" in GRAPH["engine.jets"]


@pytest.mark.parametrize("module", MODULES)
def test_imports_point_down(module):
    """Every ettcli import of ``module`` goes to its own layer or a lower one."""
    mine = layer_of(module)
    up = {dep: f"line {line}: {LAYERS[layer_of(dep)][0]}" for dep, line in GRAPH[module].items()
          if dep in GRAPH and dep != "__init__" and layer_of(dep) > mine}
    assert not up, f"{module} ({LAYERS[mine][0]}) imports upwards: {up}"


@pytest.mark.parametrize("module", ENGINE)
def test_engine_does_not_import_loader_cli_or_yaml(module):
    """No module below io (and no Monte Carlo module but validate) imports the case loader, the
    CLI, the API layer or YAML/pydantic, directly or transitively."""
    reach = _reach(module)
    bad = {name: chain for name, chain in reach.items() if name in FORBIDDEN}
    assert not bad, f"{module} reaches {sorted(bad)}: " + "; ".join(bad.values())


def test_no_import_cycles():
    """The import graph of ettcli (including imports inside functions) has no cycle."""
    cycles = [m for m in GRAPH if m in _reach(m)]
    assert not cycles, {m: _reach(m)[m] for m in cycles}


def test_static_checker_sees_a_cycle_and_an_upward_import(monkeypatch):
    """The checks can fail: a graph with a -> b -> a is reported, and an engine module that
    imports the CLI is seen reaching it."""
    monkeypatch.setitem(GRAPH, "_a_", {"_b_": 1})
    monkeypatch.setitem(GRAPH, "_b_", {"_a_": 1})
    assert "_a_" in _reach("_a_")
    monkeypatch.setitem(GRAPH, "engine._c_", {"io.case": 1})
    assert "io.case" in _reach("engine._c_")
    assert layer_of("cli.app") > layer_of("engine.jets")


#: imports every ettcli module named on its command line, each in a forked child of a process
#: that has imported only third-party packages: the child starts with no ettcli module loaded,
#: as a fresh interpreter would, without paying heyoka's import once per module
_IMPORT_ALONE = """
import importlib, os, sys
import h5py, heyoka, numpy, pydantic, rich, typer, yaml  # third party only: no ettcli module yet
assert not [m for m in sys.modules if m == "ettcli" or m.startswith("ettcli.")]
failed = []
for name in sys.argv[1:]:
    pid = os.fork()
    if pid == 0:
        try:
            importlib.import_module(name)
        except BaseException as exc:
            sys.stderr.write(f"{name}: {type(exc).__name__}: {exc}\\n")
            os._exit(1)
        os._exit(0)
    if os.waitpid(pid, 0)[1] != 0:
        failed.append(name)
print(" ".join(failed))
"""


def test_every_module_imports_alone():
    """Each module imports on its own in an interpreter where no other ettcli module is loaded
    (an import cycle hidden by import order, or a missing import, fails here)."""
    import importlib.util

    # modules of an optional extra import only where it is installed (CI installs them all)
    extras = {"montecarlo.dask_worker": "distributed"}
    mods = [f"ettcli.{m}".removesuffix(".__init__") for m in MODULES if m != "__main__"
            and (m not in extras or importlib.util.find_spec(extras[m]) is not None)]
    p = subprocess.run([sys.executable, "-c", _IMPORT_ALONE, *mods], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == [], p.stderr


def test_the_import_check_sees_a_broken_module(tmp_path):
    """The forked import check reports a module that fails to import alone."""
    (tmp_path / "broken_mod.py").write_text("import ettcli_no_such_module\n")
    p = subprocess.run([sys.executable, "-c", _IMPORT_ALONE, "broken_mod", "json"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert p.stdout.split() == ["broken_mod"], (p.stdout, p.stderr)


def test_no_flat_private_modules_left():
    """The package is folders plus the few base modules: no ``ettcli/_name.py`` module is left
    (a new module goes to the folder of its layer)."""
    assert not [p.name for p in PKG.glob("_*.py") if p.name not in {"__init__.py", "__main__.py"}]


def test_integrator_option_defaults_are_the_defaults_file():
    """IntegratorOptions' defaults (for Python users) equal configs/defaults.yaml's integrator
    block (for case files): one set of values, checked."""
    import dataclasses

    import yaml

    from ettcli.model.options import IntegratorOptions

    data = yaml.safe_load((ROOT / "configs" / "defaults.yaml").read_text())["integrator"]
    assert dataclasses.asdict(IntegratorOptions()) == data


#: the CLI layer: the command line and its own input parsing
CLI_LAYER = {m for m in MODULES if layer_of(m) == layer_of("cli.app")}
FLAG = re.compile(r"--[a-z]")


def test_no_cli_flag_names_below_the_cli_layer():
    """`git grep -- '--[a-z]'` finds no flag name outside the CLI layer: library messages use
    neutral option names (``samples``, inline ```max_moment```), which the CLI maps to flags."""
    hits = []
    for m in MODULES:
        if m in CLI_LAYER:
            continue
        path = PKG / (m.replace(".", "/") + ".py")
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if FLAG.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, hits


def test_library_modules_do_not_import_the_cli_layer():
    """Only the CLI layer imports the CLI layer (the library never reaches up to it)."""
    bad = {m: sorted(set(GRAPH[m]) & CLI_LAYER) for m in MODULES if m not in CLI_LAYER and set(GRAPH[m]) & CLI_LAYER}
    assert not bad, bad


@pytest.mark.parametrize("where, message, expected", [
    ("samples", "got 0; give a positive number", "--samples: got 0; give a positive number"),
    ("max_moment", "lower `max_moment` or the number", "--max-moment: lower --max-moment or the number"),
    ("resume", "no checkpoint x; run without `resume`", "--resume: no checkpoint x; run without --resume"),
    ("case.yaml: event.t_max", "got -1", "case.yaml: event.t_max: got -1"),  # YAML paths are left alone
    ("samples_x", "`unknown` stays", "samples_x: `unknown` stays"),  # only known names are mapped
])
def test_the_cli_maps_neutral_locations_to_flags(where, message, expected):
    """The CLI's error line names the flag a user typed for a library error's neutral location."""
    from ettcli.cli.inputs import error_line
    from ettcli.errors import InputError

    assert error_line(InputError(where, message)) == expected


def test_settings_defaults_are_the_defaults_file():
    """One set of defaults: the pydantic models' defaults (used when a model is built in Python)
    equal configs/defaults.yaml (which a case's settings are merged over), key by key; training
    defaults live in the file only (TrainingSpec has no defaults for them)."""
    import yaml

    from ettcli.io.config import Settings, TrainingSpec

    data = yaml.safe_load((ROOT / "configs" / "defaults.yaml").read_text())
    model = Settings().model_dump(by_alias=True)
    model["cache"].pop("directory")  # refused when set: not a setting (see CacheSettings)
    model["executor"].pop("scheduler")  # likewise (see ExecutorSettings): a flag only
    training = data.pop("training")
    model.pop("training")
    assert model == data
    for key in training:
        assert TrainingSpec.model_fields[key].is_required(), f"training.{key} has a second default"
