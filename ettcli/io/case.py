"""Loading a case file: YAML -> validated :class:`~ettcli.io.config.Case` + merged settings.

Settings come from ``configs/defaults.yaml`` (shipped inside the package as
``ettcli.configs``), overridden key by key by the case's ``settings:`` block.
"""

from __future__ import annotations

import difflib
import hashlib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from ..atomic import note_input
from ..errors import InputError, fmt_value, raise_all
from ..model.expressions import name_problem, parse
from ..uncertainty.distributions import check_uncertainty_names  # noqa: F401 (re-exported: it lived here)
from .config import Case, EventSpec, FixedTimeSpec, Settings, SwitchEventSpec, validate_model

__all__ = ["LoadedCase", "load_case", "load_defaults", "merge_settings", "safe_load_unique"]


class DuplicateKey(Exception):
    """A YAML mapping that gives a key twice (``path`` is the mapping's dotted YAML path)."""

    def __init__(self, path: str, key, line: int, first_line: int):
        super().__init__(f"duplicate key {key!r}")
        self.path, self.key, self.line, self.first_line = path, key, line, first_line


def _check_unique(root) -> None:
    """Raise :class:`DuplicateKey` for the first mapping in the node tree that repeats a key.

    Merge keys (``<<: *anchor``) are exempt: overriding merged keys is what they are for.
    Iterative (no recursion), and each node once (aliases may form cycles).
    """
    seen_nodes = set()
    stack = [(root, "")]
    while stack:
        node, path = stack.pop()
        if id(node) in seen_nodes:
            continue
        seen_nodes.add(id(node))
        if isinstance(node, yaml.MappingNode):
            first: dict = {}
            for key_node, value_node in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    stack.append((value_node, path))
                    continue
                key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
                if key is not None:
                    ident = (key_node.tag, key)
                    if ident in first:
                        raise DuplicateKey(path, key, key_node.start_mark.line + 1, first[ident])
                    first[ident] = key_node.start_mark.line + 1
                stack.append((value_node, f"{path}.{key}" if path else str(key)))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, f"{path}[{i}]") for i, v in enumerate(node.value))


#: The most nodes a YAML document may expand to, its aliases counted each time they are used
#: (the largest shipped case has ~2,000): a 1.3 KB "billion laughs" file of nested aliases
#: expanded to 3 GB while it was validated and echoed
MAX_YAML_NODES = 100_000


class YamlLimit(ValueError):
    """A YAML document too large once its aliases are expanded, recursive, or nested too deeply."""


def _expanded_size(root) -> int:
    """The number of nodes of the document with every alias expanded, counted without expanding
    them (each node's size once, memoised); :class:`YamlLimit` past :data:`MAX_YAML_NODES` or
    for a node that contains itself."""
    size: dict[int, int] = {}
    stack = [(root, False)]
    on_path: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            children = ([n for kv in node.value for n in kv] if isinstance(node, yaml.MappingNode)
                        else list(node.value) if isinstance(node, yaml.SequenceNode) else [])
            size[key] = 1 + sum(size[id(c)] for c in children)
            if size[key] > MAX_YAML_NODES:
                raise YamlLimit(f"its aliases expand it to more than {MAX_YAML_NODES:,} values (from line "
                                f"{node.start_mark.line + 1}); write the values out, or use fewer nested aliases")
            continue
        if key in size:
            continue
        if key in on_path:
            raise YamlLimit(f"an alias at line {node.start_mark.line + 1} contains itself (a recursive structure); "
                            "ett reads plain data: remove the recursion")
        on_path.add(key)
        stack.append((node, True))
        if isinstance(node, yaml.MappingNode):
            stack.extend((n, False) for kv in node.value for n in kv if id(n) not in size)
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((n, False) for n in node.value if id(n) not in size)
    return size[id(root)]


def safe_load_unique(text: str):
    """``yaml.safe_load(text)``, except that a mapping giving a key twice raises
    :class:`DuplicateKey` (PyYAML would silently keep the last value), and a document that its
    aliases expand past :data:`MAX_YAML_NODES` values, that contains itself, or that is nested
    deeper than the parser's recursion allows raises :class:`YamlLimit`."""
    loader = yaml.SafeLoader(text)
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:
            raise YamlLimit("it is nested too deeply to parse (hundreds of levels of brackets or indentation, or more); "
                            "write plain data") from None
        if node is None:
            return None
        _check_unique(node)
        _expanded_size(node)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def duplicate_key_error(where: str, exc: DuplicateKey) -> InputError:
    """The one-line error of a repeated key in the YAML file ``where`` names."""
    at = f"{where} {exc.path}" if exc.path else where.rstrip(":")
    return InputError(at, f"the key {exc.key!r} is given twice (lines {exc.first_line} and {exc.line}); YAML "
                          "would keep only the last one silently; remove or rename one of them")


def _read_yaml(path: Path, where: str, what: str = "the case YAML file (e.g. cases/kepler_sphere/case.yaml)"
               ) -> tuple[str, Any]:
    if path.exists() and not path.is_dir() and not path.is_file():  # a FIFO waits forever, /dev/zero never ends
        raise InputError(where, f"{str(path)!r} is not a regular file; give {what}")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(where, f"file not found; check the path {str(path)!r}") from None
    except IsADirectoryError:
        raise InputError(where, f"is a directory; give {what}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:  # not a syntax slip: a binary file, or text in another encoding
        if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
            raise InputError(where, "UTF-16 or UTF-32 text (its byte-order mark); save the file as UTF-8") from None
        if raw.startswith(b"\x89HDF\r\n\x1a\n") or b"\x00" in raw[:4096]:
            kind = " (an HDF5 file)" if raw.startswith(b"\x89HDF") else ""
            raise InputError(where, f"not a text file{kind}; give {what}") from None
        raise InputError(where, f"not UTF-8 text: byte {exc.start} ({raw[exc.start]:#04x}) is not UTF-8 (an accent "
                                "in another encoding?); save the file as UTF-8") from None
    try:
        data = safe_load_unique(text)
    except DuplicateKey as exc:
        raise duplicate_key_error(f"{where}:", exc) from None
    except YamlLimit as exc:
        raise InputError(where, f"not accepted: {exc}") from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        at = f" at line {line + 1}" if line is not None else ""
        raise InputError(where, f"not valid YAML{at}: {getattr(exc, 'problem', exc)}; fix the syntax (quote "
                                "expressions that contain ': ', ' #' or, inside [...] lists, brackets or commas)") from None
    return text, data


def load_defaults() -> dict:
    text = resources.files("ettcli.configs").joinpath("defaults.yaml").read_text()
    try:
        data = safe_load_unique(text) or {}
    except DuplicateKey as exc:
        raise duplicate_key_error("configs/defaults.yaml:", exc) from None
    validate_model(Settings, data, "configs/defaults.yaml:")
    return data


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def merge_settings(overrides: dict, where: str) -> Settings:
    return validate_model(Settings, _deep_merge(load_defaults(), overrides or {}), where)


@dataclass
class LoadedCase:
    """A validated case and where it came from (the case loader's product; the engine never reads it).

    Attributes:
        path, text, sha256: the file, its text and the text's SHA-256.
        model: the validated :class:`~ettcli.io.config.Case`.
        settings: the merged settings (``configs/defaults.yaml`` overridden by ``settings:``).
        where: the prefix of its error locations (``"path:"``).

    Example:
        >>> import ettcli
        >>> ettcli.load_case("cases/kepler_sphere/case.yaml").outputs
        ['x', 'y', 'vx', 'vy', 't']
    """

    path: Path
    text: str
    sha256: str
    model: Case
    settings: Settings
    where: str = field(default="")
    #: the file the ``training:`` block was read from instead of the case (:func:`override_training`), and its SHA-256
    training_file: Path | None = None
    training_sha256: str | None = None

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def directory(self) -> Path:
        return self.path.parent

    def resolve(self, rel: str) -> Path:
        p = Path(rel).expanduser()
        return p if p.is_absolute() else self.directory / p

    def at(self, key: str) -> str:
        """The error location of a YAML path in this file (``training...`` in the training file
        when the block came from one)."""
        if self.training_file is not None and (key == "training" or key.startswith("training.")):
            return f"{self.training_file}: {key}"
        return f"{self.where} {key}"

    @property
    def outputs(self) -> list[str]:
        c = self.model
        if c.outputs is not None:
            return list(c.outputs)
        return list(c.state) + (["t"] if c.is_event else [])


def load_case(path: str | Path) -> LoadedCase:
    """Read, validate and cross-check the case file at ``path``.

    Args:
        path: the case YAML file (``docs/case-format.md``).

    Returns:
        A :class:`LoadedCase`: the validated model, the merged settings, the text and its hash.

    Raises:
        InputError: every problem of the file, named by its YAML path.

    Example:
        >>> import ettcli
        >>> ettcli.load_case("cases/kepler_sphere/case.yaml").name
        'kepler_sphere'
    """
    path = Path(path)
    where = f"{path}:"
    text, data = _read_yaml(path, where.rstrip(":"))
    note_input(path, "the case file")
    if not isinstance(data, dict):
        raise InputError(str(path), f"expected a mapping at the top level, got {fmt_value(data)}; "
                                    "see docs/case-format.md")
    errors, model, settings = [], None, None
    try:
        model = validate_model(Case, data, where, context={"where": where})
    except InputError as exc:
        errors.append(exc)
    raw = model.settings if model is not None else (data.get("settings") if isinstance(data, dict) else None)
    if isinstance(raw, dict):  # the settings' errors in the same report as the case's
        try:
            settings = merge_settings(raw, f"{where} settings")
        except InputError as exc:
            errors.append(exc)
    raise_all(errors)
    case = LoadedCase(path=path, text=text, sha256=hashlib.sha256(text.encode()).hexdigest(), model=model,
                      settings=settings, where=where)
    _cross_check(case)
    return case


def _check_name(case: LoadedCase, key: str, name: str, taken: dict[str, str], kind: str):
    problem = name_problem(name)
    if problem is not None:
        raise InputError(case.at(key), problem)
    if name in taken:
        raise InputError(case.at(key), f"{name!r} is already used as a {taken[name]}; names must be unique")
    taken[name] = kind


def _closest(name: str, choices) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices`` to a misspelled ``name``, or ""."""
    best = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1)
    return f"; did you mean {best[0]!r}?" if best else ""


def _misspelt(name: str, given, names) -> str:
    """For a missing ``name``: a given key that is no name and is closest to it (its misspelling)."""
    stray = [k for k in given if k not in names]
    best = difflib.get_close_matches(name, stray, n=1)
    return f" (is {best[0]!r} a misspelling of it?)" if best else ""


def _cross_check(case: LoadedCase) -> None:
    c = case.model
    taken: dict[str, str] = {}
    for i, s in enumerate(c.state):
        _check_name(case, f"state[{i}]", s, taken, "state")
    for group, kind in (("parameters", "parameter"), ("definitions", "definition"), ("networks", "network")):
        for name in getattr(c, group):
            _check_name(case, f"{group}.{name}", name, taken, kind)
    for n in c.controls:
        _check_name(case, f"controls.{n}", n, taken, "control")
    if c.gravity is not None:
        g = c.gravity
        for i, n in enumerate(g.acceleration):
            _check_name(case, f"gravity.acceleration[{i}]", n, taken, "gravity name")
        if g.potential is not None:
            _check_name(case, "gravity.potential", g.potential, taken, "gravity name")
        for i, e in enumerate(g.position):
            parse(e, case.at(f"gravity.position[{i}]"))
        from ..model.gravity import load_mascons

        load_mascons(case.resolve(g.file), case.at("gravity.file"))  # checked before any work
    if c.boundary_conditions is not None and getattr(c.event, "switch", None) is not None \
            and getattr(c.event, "t_max", None) is not None:
        raise InputError(case.at("event.t_max"), f"got {c.event.t_max!r}; with boundary_conditions the switch is "
                                                 "looked for up to the final time they solve for, and t_max would be "
                                                 "ignored: remove it")
    states = list(c.state)
    if (c.dynamics is None) == (c.hamiltonian is None):
        raise InputError(case.at("dynamics"), "give either 'dynamics' (right-hand sides) or 'hamiltonian' "
                                              "(coordinates, momenta, expression), exactly one of them")
    if c.hamiltonian is not None:
        h = c.hamiltonian
        both = list(h.coordinates) + list(h.momenta)
        for i, v in enumerate(both):
            key = f"hamiltonian.{'coordinates' if i < len(h.coordinates) else 'momenta'}"
            if v not in states:
                raise InputError(case.at(key), f"{v!r} is not a state; states are {', '.join(states)}")
        if sorted(both) != sorted(states):
            missing = [s for s in states if s not in both]
            twice = sorted({v for v in both if both.count(v) > 1})
            raise InputError(case.at("hamiltonian"), f"coordinates and momenta must name every state once "
                                                     f"(missing: {missing or 'none'}, repeated: {twice or 'none'})")
        parse(h.expression, case.at("hamiltonian.expression"))
    for s in states:
        if c.dynamics is not None and s not in c.dynamics:
            raise InputError(case.at("dynamics"), f"no right-hand side for state {s!r}; add '{s}: <expression>'"
                                                  f"{_misspelt(s, c.dynamics, states)}")
        if s not in c.initial_state:
            raise InputError(case.at("initial_state"), f"no initial value for state {s!r}; add '{s}: <number>'"
                                                       f"{_misspelt(s, c.initial_state, states)}")
    for k in c.dynamics or {}:
        if k not in states:
            raise InputError(case.at(f"dynamics.{k}"), f"{k!r} is not a state; states are {', '.join(states)}"
                                                       f"{_closest(k, states)}")
    for k in c.initial_state:
        if k not in states:
            raise InputError(case.at(f"initial_state.{k}"), f"{k!r} is not a state; states are {', '.join(states)}"
                                                            f"{_closest(k, states)}")
    # every expression must at least parse; names are resolved when the system is built
    for k, v in c.definitions.items():
        parse(v, case.at(f"definitions.{k}"))
    for k, v in (c.dynamics or {}).items():
        parse(v, case.at(f"dynamics.{k}"))
    for n, ctl in c.controls.items():
        for key in ("switching_function", "when_positive", "when_negative"):
            parse(getattr(ctl, key), case.at(f"controls.{n}.{key}"))
    if c.boundary_conditions is not None:
        bc = c.boundary_conditions
        for i, u in enumerate(bc.unknowns):
            if u not in states:
                raise InputError(case.at(f"boundary_conditions.unknowns[{i}]"),
                                 f"{u!r} is not a state; the unknowns are initial values of states")
            if u in c.expansion.variables:
                raise InputError(case.at(f"boundary_conditions.unknowns[{i}]"),
                                 f"{u!r} is also an expansion variable; an initial value is either given "
                                 "(and perturbed) or solved for, not both")
        n_unknown = len(bc.unknowns) + (0 if isinstance(bc.final_time, float) else 1)
        if len(bc.conditions) != n_unknown:
            raise InputError(case.at("boundary_conditions.conditions"),
                             f"{len(bc.conditions)} conditions for {n_unknown} unknowns (the listed initial values"
                             f"{' and the free final time' if n_unknown > len(bc.unknowns) else ''}); give as many "
                             "conditions as unknowns")
        for i, e in enumerate(bc.conditions):
            parse(e, case.at(f"boundary_conditions.conditions[{i}]"))
    if isinstance(c.event, SwitchEventSpec) and c.event.switch not in c.controls:
        raise InputError(case.at("event.switch"), f"{c.event.switch!r} is not a control; controls are "
                                                  f"{', '.join(c.controls) or '(none)'}")
    for n, spec in c.networks.items():
        for i, e in enumerate(spec.inputs):
            parse(e, case.at(f"networks.{n}.inputs[{i}]"))
    if isinstance(c.event, EventSpec):
        parse(c.event.expression, case.at("event.expression"))
        if not c.event.t_max > c.t0:
            raise InputError(case.at("event.t_max"), f"must be later than t0 = {c.t0}, got {c.event.t_max}")
    elif isinstance(c.event, FixedTimeSpec) and c.event.time == c.t0:
        raise InputError(case.at("event.time"), f"equals t0 = {c.t0}; the map would be the identity")
    expandable = states + list(c.parameters)
    seen = set()
    for i, v in enumerate(c.expansion.variables):
        if v not in expandable:
            raise InputError(case.at(f"expansion.variables[{i}]"),
                             f"{v!r} is neither a state nor a parameter; choose from {', '.join(expandable)}"
                             f"{_closest(v, expandable)}")
        if v in seen:
            raise InputError(case.at(f"expansion.variables[{i}]"), f"{v!r} is listed twice")
        seen.add(v)
    allowed_out = states + ["t"]
    for i, o in enumerate(c.outputs or []):
        if o not in allowed_out:
            raise InputError(case.at(f"outputs[{i}]"), f"{o!r} is not an output; choose states or 't' "
                                                       f"({', '.join(allowed_out)})")
    if c.outputs is not None and len(set(c.outputs)) != len(c.outputs):
        raise InputError(case.at("outputs"), f"lists a name twice: {c.outputs}")
    if c.uncertainty is not None:
        check_uncertainty_names(c.uncertainty, list(c.expansion.variables), case.at("uncertainty"))
    # settings that a command checks only later: here, so that the error comes before any work
    axes = case.settings.validate_.plot_axes
    for i, a in enumerate(axes or []):
        if a not in case.outputs:
            raise InputError(case.at(f"settings.validate.plot_axes[{i}]"), f"{a!r} is not an output; choose from "
                                                                         f"{', '.join(case.outputs)}")
        if a in axes[:i]:
            raise InputError(case.at(f"settings.validate.plot_axes[{i}]"),
                             f"{a!r} is listed twice; name each axis once")
    # (a case without networks may carry a cloning block for 'ett generate' alone, e.g. the
    # drone case before its G&CNET exists: 'ett train' refuses it when it runs)
    if c.training is not None and (c.networks or not isinstance(c.training, dict)
                                   or c.training.get("mode") != "cloning"):
        _check_mode_blocks(case, training_spec(case))


def override_weights(case: LoadedCase, items: list[str] | None, flag: str = "`weights`") -> None:
    """Point networks at other weights files: ``NAME=PATH`` items (relative to the working
    directory), as the CLI's weights option gives them. The case file is not touched."""
    seen: dict[str, str] = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(flag, f"got {item!r}; write NAME=PATH, e.g. {flag} u=results/u.h5")
        name, path = item.split("=", 1)
        name = name.strip()
        if name not in case.model.networks:
            raise InputError(flag, f"{name!r} is not a network of {case.path}; networks are "
                                   f"{', '.join(case.model.networks) or '(none)'}")
        if not path.strip():
            raise InputError(flag, f"got {item!r} with no path; write NAME=PATH, e.g. {flag} {name}=results/{name}.h5")
        if name in seen:  # the last one silently won
            raise InputError(flag, f"network {name!r} given twice ({seen[name]!r} and {item!r}); give it once")
        seen[name] = item
        case.model.networks[name].weights = str(Path(path).expanduser().resolve())


def override_training(case: LoadedCase, path, flag: str = "`training`") -> None:
    """Train with the ``training:`` block of the YAML file ``path`` instead of the case's: a
    second way to train the same case (the drone's DAgger stage beside its closed-loop one)
    without a second copy of its model. Paths in the block are relative to the case file, as if
    it were the case's own; its errors name the file, and the weights record it with its
    SHA-256. The block is checked now, before any work. The case file is not touched."""
    given = Path(path)
    text, data = _read_yaml(given.expanduser(), flag, "a YAML file holding a training: block")
    note_input(given, "the training file")
    if not isinstance(data, dict) or set(data) != {"training"} or not isinstance(data["training"], dict):
        keys = sorted(data) if isinstance(data, dict) else fmt_value(data)
        raise InputError(flag, f"{str(given)!r} holds {keys}; a training file holds one mapping, 'training:', as a "
                               "case's training block (see docs/case-format.md)")
    case.model.training = data["training"]
    case.training_file = given
    case.training_sha256 = hashlib.sha256(text.encode()).hexdigest()
    _check_mode_blocks(case, training_spec(case))


def _check_mode_blocks(case: LoadedCase, spec) -> None:
    """The training mode's own blocks (data, closed_loop, dagger), validated."""
    if spec.mode == "closed_loop":
        spec.closed_loop_model(case.at("training"))
    else:
        spec.data_model(case.at("training"))
    if spec.mode == "dagger":
        spec.dagger_model(case.at("training"))


def override_init_weights(case: LoadedCase, path, flag: str = "`init_weights`") -> None:
    """Start a closed_loop or dagger training from the network in ``path`` (relative to the
    working directory) instead of the block's ``init_weights``; its shapes are checked against
    the trained network's now, before any work. The case file is not touched."""
    from ..model.networks import load_weights

    spec = training_spec(case)
    if spec.mode not in ("closed_loop", "dagger"):
        raise InputError(flag, f"starts closed_loop or dagger training from a network; this case trains in "
                               f"{spec.mode} mode (training.mode): remove the option")
    given = Path(path)
    resolved = given.expanduser().resolve()
    if not resolved.is_file():
        raise InputError(flag, f"{str(given)!r}: no such file; give the weights file (.h5) of the network to start "
                               "from")
    load_weights(case.model.networks[spec.network], resolved, flag)
    case.model.training[spec.mode]["init_weights"] = str(resolved)


def _mentioned(network: str, c) -> bool:
    """Whether the case's dynamics (its equations, Hamiltonian or definitions) use ``network`` (the
    parser's own reading of ``network[k]``; the texts parsed when the case was loaded)."""
    texts = list((c.dynamics or {}).values()) + list((c.definitions or {}).values())
    if c.hamiltonian is not None:
        texts.append(c.hamiltonian.expression)
    return any(network in parse(t, "dynamics").networks for t in texts)


def training_spec(case: LoadedCase):
    """The case's ``training:`` block over the defaults, validated; InputError if absent."""
    from .config import TrainingSpec

    c = case.model
    if c.training is None:
        raise InputError(case.at("training"), "missing: 'ett train' needs a training block (mode, data, ...); "
                                              "see docs/case-format.md")
    spec = validate_model(TrainingSpec, _deep_merge(dict(case.settings.training), c.training), case.at("training"))
    nets = list(c.networks)
    if spec.network is None:
        if len(nets) != 1 and spec.mode in ("cloning", "closed_loop", "dagger") or not nets and not spec.parameters:
            raise InputError(case.at("training.network"), f"missing: name the network to train ({', '.join(nets)})")
        spec.network = nets[0] if len(nets) == 1 else None
        if spec.network is not None and spec.mode == "trajectory" and spec.parameters and \
                not _mentioned(spec.network, c):  # a physical-parameter fit in a case whose network is elsewhere (the event)
            spec.network = None
    elif spec.network not in nets:
        raise InputError(case.at("training.network"), f"{spec.network!r} is not a network; networks are "
                                                      f"{', '.join(nets) or '(none)'}")
    for i, p in enumerate(spec.parameters):
        if p not in c.parameters:
            raise InputError(case.at(f"training.parameters[{i}]"), f"{p!r} is not a physical parameter; parameters "
                                                                   f"are {', '.join(c.parameters)}")
        if p in spec.parameters[:i]:  # heyoka's variational system refused the repeat: an internal error
            raise InputError(case.at(f"training.parameters[{i}]"), f"{p!r} is listed twice; list each parameter once")
    if spec.mode in ("cloning", "closed_loop", "dagger") and spec.parameters:
        raise InputError(case.at("training.parameters"), f"{spec.mode} mode trains a network alone; remove "
                                                         "'parameters'")
    if spec.mode in ("closed_loop", "dagger") and spec.network is None:
        raise InputError(case.at("training.network"), f"missing: {spec.mode} mode trains a network; the case has none")
    for key in ("gradient", "tolerance", "loss_scale"):  # the case's own keys (the defaults hold every mode's)
        if spec.mode in ("cloning", "closed_loop", "dagger") and key in c.training:  # trained without a word (a review)
            what = {"cloning": "cloning fits pairs", "closed_loop": "closed_loop flies RK4 at closed_loop.step",
                    "dagger": "dagger fits pairs and flies at dagger.tolerance"}[spec.mode]
            raise InputError(case.at(f"training.{key}"), f"is a trajectory-mode option (the integration of the "
                                                         f"observed arcs); {what} and does not use it: remove it")
    if spec.mode == "dagger" and "checkpoint_every" in c.training:
        raise InputError(case.at("training.checkpoint_every"), "dagger mode keeps no checkpoint (a round is flights "
                                                               "and optimal-control solves): remove it")
    if spec.mode == "dagger" and "validation_fraction" in c.training:
        raise InputError(case.at("training.validation_fraction"), "dagger mode holds out no data (each round's "
                                                                  "new labels are scored before it trains on them, "
                                                                  "and its monitor flies the network): remove it")
    if spec.mode == "closed_loop" and "validation_fraction" in c.training:
        raise InputError(case.at("training.validation_fraction"), "closed_loop mode holds out no data (its "
                                                                  "held-out flights are closed_loop.monitor): "
                                                                  "remove it")
    for k in spec.loss_scale or {}:
        if k not in c.state:
            raise InputError(case.at(f"training.loss_scale.{k}"), f"{k!r} is not a state")
    states = spec.data.get("states") if spec.mode == "trajectory" and isinstance(spec.data, dict) else None
    for k in states or {}:  # a key that is not a state was ignored
        if k not in c.state:
            raise InputError(case.at(f"training.data.states.{k}"), f"{k!r} is not a state; states are "
                                                                   f"{', '.join(c.state)}")
    return spec
