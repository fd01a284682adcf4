"""The layering of ettcli, checked statically (ast) and by importing every module alone.

Layers, bottom up (docs/architecture.md): the engine (plain objects: problems, systems,
polynomials, integrators, the expansion, the statistics of a map), then the case loader
(YAML -> validated case -> problem) and the API, then the commands, then the CLI.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ettcli"
MODULES = sorted(p.stem for p in PKG.glob("*.py"))

#: the engine: modules that take plain objects and must not reach the case loader, the CLI or YAML
ENGINE = ["_atomic", "_cache", "_distributions", "_errors", "_ettmap", "_event_function", "_expansion",
          "_expansion_rescaled", "_expr", "_integrators", "_jets", "_taylor_jets", "_map_inversion", "_moments", "_montecarlo",
          "_networks", "_options", "_polynomial", "_problem", "_progress", "_segments", "_sensitivities",
          "_statistics", "_system", "_trust", "_version"]
#: what the engine must not import, directly or through another module
FORBIDDEN = {"_case", "_config", "cli", "_api", "yaml", "pydantic", "typer"}


def _imports(module: str) -> dict[str, int]:
    """``{imported name: line}`` of every import in ``module`` (module level and inside functions;
    ``if TYPE_CHECKING:`` blocks excluded: they do not run). Package-relative imports are named
    by module (``_case``); third-party ones by their top-level package (``yaml``)."""
    tree = ast.parse((PKG / f"{module}.py").read_text())
    typing_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            typing_only.update(id(n) for n in ast.walk(node))
    out: dict[str, int] = {}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                names = [node.module] if node.module else [a.name for a in node.names]
                for n in names:
                    out.setdefault(n.split(".")[0], node.lineno)
            elif node.level == 0 and node.module:
                top = node.module.split(".")[0]
                out.setdefault(top, node.lineno)
        elif isinstance(node, ast.Import):
            for a in node.names:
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


def test_engine_list_is_current():
    """Every engine module exists (a renamed module must be renamed here too)."""
    assert set(ENGINE) <= set(MODULES)


@pytest.mark.parametrize("module", ENGINE)
def test_engine_does_not_import_loader_cli_or_yaml(module):
    """No engine module imports the case loader (_case, _config), the CLI, the API layer or
    YAML/pydantic, directly or transitively."""
    reach = _reach(module)
    bad = {name: chain for name, chain in reach.items() if name in FORBIDDEN}
    assert not bad, f"{module} reaches {sorted(bad)}: " + "; ".join(bad.values())


def test_no_import_cycles():
    """The import graph of ettcli (including imports inside functions) has no cycle."""
    cycles = [m for m in GRAPH if m in _reach(m)]
    assert not cycles, {m: _reach(m)[m] for m in cycles}


def test_static_checker_sees_a_cycle(tmp_path, monkeypatch):
    """The cycle check can fail: a graph with a -> b -> a is reported."""
    monkeypatch.setitem(GRAPH, "_a_", {"_b_": 1})
    monkeypatch.setitem(GRAPH, "_b_", {"_a_": 1})
    assert "_a_" in _reach("_a_")
    monkeypatch.setitem(GRAPH, "_c_", {"_case": 1})
    assert "_case" in _reach("_c_")


def test_every_module_imports_alone():
    """Each module imports in a fresh interpreter on its own (an import cycle hidden by import
    order, or a missing import, fails here). Two at a time (the CI machine has two cores)."""
    import importlib.util

    # modules of an optional extra import only where it is installed (CI installs them all)
    extras = {"_dask_worker": "distributed"}
    mods = [f"ettcli.{m}" for m in MODULES if m != "__main__"
            and (m not in extras or importlib.util.find_spec(extras[m]) is not None)] + ["ettcli"]
    failures = []
    procs: list = []
    for mod in mods + [None, None]:
        if mod is not None:
            procs.append((mod, subprocess.Popen([sys.executable, "-c", f"import {mod}"], cwd=ROOT,
                                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
        while procs and (len(procs) >= 2 or mod is None):
            name, p = procs.pop(0)
            _, err = p.communicate(timeout=120)
            if p.returncode != 0:
                failures.append(f"{name}: {err.strip().splitlines()[-1] if err.strip() else p.returncode}")
    assert not failures, failures


def test_integrator_option_defaults_are_the_defaults_file():
    """IntegratorOptions' defaults (for Python users) equal configs/defaults.yaml's integrator
    block (for case files): one set of values, checked."""
    import dataclasses

    import yaml

    from ettcli._options import IntegratorOptions

    data = yaml.safe_load((ROOT / "configs" / "defaults.yaml").read_text())["integrator"]
    assert dataclasses.asdict(IntegratorOptions()) == data


#: the CLI layer: the command line and its own input parsing
CLI_LAYER = {"cli", "__main__"} | {m for m in MODULES if m.startswith("_cli_")}
FLAG = __import__("re").compile(r"--[a-z]")


def test_no_cli_flag_names_below_the_cli_layer():
    """`git grep -- '--[a-z]'` finds no flag name outside the CLI layer: library messages use
    neutral option names (``samples``, inline ```max_moment```), which the CLI maps to flags."""
    hits = []
    for m in MODULES:
        if m in CLI_LAYER:
            continue
        for i, line in enumerate((PKG / f"{m}.py").read_text().splitlines(), 1):
            if FLAG.search(line):
                hits.append(f"ettcli/{m}.py:{i}: {line.strip()}")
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
    from ettcli._cli_inputs import error_line
    from ettcli._errors import InputError

    assert error_line(InputError(where, message)) == expected


def test_settings_defaults_are_the_defaults_file():
    """One set of defaults: the pydantic models' defaults (used when a model is built in Python)
    equal configs/defaults.yaml (which a case's settings are merged over), key by key; training
    defaults live in the file only (TrainingSpec has no defaults for them)."""
    import yaml

    from ettcli._config import Settings, TrainingSpec

    data = yaml.safe_load((ROOT / "configs" / "defaults.yaml").read_text())
    model = Settings().model_dump(by_alias=True)
    model["cache"].pop("directory")  # refused when set: not a setting (see CacheSettings)
    model["executor"].pop("scheduler")  # likewise (see ExecutorSettings): a flag only
    training = data.pop("training")
    model.pop("training")
    assert model == data
    for key in training:
        assert TrainingSpec.model_fields[key].is_required(), f"training.{key} has a second default"
