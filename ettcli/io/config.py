"""The case file and the settings, as strict pydantic models.

Every model forbids unknown keys (a misspelled one gets the closest allowed key suggested).
Validation errors become :class:`InputError` lines naming the file, the dotted YAML path, the
value received and what is expected, all of a model's errors at once (up to five); see
:func:`validate_model`. Cross-field rules (every state has a right-hand side, expansion
variables exist, ...) are checked in :mod:`ettcli.io.case`, which knows the file name.
"""

from __future__ import annotations

import difflib
import math
import types
import typing
from typing import Annotated, Any, Literal, Optional, Union

import pydantic
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    RootModel,
    Tag,
    ValidationInfo,
    field_validator,
    model_validator,
)

from ..errors import InputError, fmt_value, raise_all

#: the largest seed: files store seeds as HDF5 64-bit integers
MAX_SEED = 2**63 - 1
#: the most samples a command may be asked for (2^53: numpy's array dimensions stop short of
#: 2^63, and an integer count stays exact in a float); memory runs out long before
MAX_SAMPLES = 2**53

EPS = 2.220446049250313e-16

#: torch's Adam applies the learning rate to the (float32) weights, and its first step divides
#: it by 1 - beta1 = 0.1: past the largest float32 (3.4e38) / 10 torch raised an overflow error,
#: an internal error rather than a message (1e38 did, 3e37 trains and diverges, which is named)
MAX_LEARNING_RATE = 3.4e37


def _learning_rate(v: float) -> float:
    if not v <= MAX_LEARNING_RATE:
        raise ValueError(f"at most {MAX_LEARNING_RATE:.3g} (Adam's first step, 10x the rate, must be a float32, "
                         f"the weights' type), got {v:g}; Adam's learning rates are typically 1e-4..1e-2")
    return v


LearningRate = Annotated[float, Field(gt=0), AfterValidator(_learning_rate)]


def _expr_text(v):
    if isinstance(v, bool):
        return v  # let pydantic reject it
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"got {fmt_value(v)} (YAML .inf or .nan); an expression must be finite: give a finite "
                         "number or a formula")
    if isinstance(v, (int, float)):
        return repr(float(v))
    return v


Expr = Annotated[str, BeforeValidator(_expr_text)]


class Strict(BaseModel):
    """Base of every model: unknown keys are errors, and so are non-finite numbers (.inf, .nan)."""

    model_config = ConfigDict(extra="forbid", frozen=False, allow_inf_nan=False)


# --------------------------------------------------------------------------- settings
class IntegratorSettings(Strict):
    tolerance: float = Field(EPS, gt=0, lt=1)
    compact_mode: bool = True
    high_accuracy: bool = False


class CacheSettings(Strict):
    """``settings.cache``. Only ``enabled`` is a setting: the directory is not the case's to choose."""

    enabled: bool = True
    directory: None = None  # refused when set: see _no_directory

    @field_validator("directory", mode="before")
    @classmethod
    def _no_directory(cls, v):
        """A case file must not choose where ett unpickles integrators from (that would run code)."""
        if v is not None:
            raise ValueError(f"got {fmt_value(v)}, but a case file cannot choose the integrator cache directory "
                             "(ett loads code from it); remove this key and pass `cache_dir` DIR or set "
                             "ETT_CACHE_DIR")
        return v


class EngineSettings(Strict):
    jets: Literal["directional", "multivariate"] = "directional"
    threads: Optional[int] = Field(None, ge=1, strict=True)  # directional batches in parallel; None: all cores
    jet_integrator: Literal["extrapolation", "taylor"] = "extrapolation"  # how the directional jets are integrated


class PropagateSettings(Strict):
    samples: int = Field(1_000_000, ge=1, le=MAX_SAMPLES)
    max_moment: int = Field(4, ge=2, le=8)  # as the max_moment option: order 1 alone has no variance
    trust_warn: float = Field(1e-2, gt=0)


class ValidateSettings(Strict):
    samples: int = Field(10_000, ge=2, le=MAX_SAMPLES)  # a standard deviation needs two
    batch_size: int = Field(8, ge=1, le=64)
    threads: Optional[int] = Field(None, ge=1)
    # samples per Monte Carlo chunk (a multiple of batch_size): each chunk has its own seed, so this
    # (with the seed) fixes the draws; the executor running the chunks does not change them
    chunk_size: int = Field(4096, ge=1)
    plot_axes: Optional[list[str]] = Field(None, min_length=2, max_length=3)
    plot_color: Literal["density", "deviation"] = "density"
    plot_scale: float = Field(1.0, gt=0)  # multiplies distances in the 'deviation' colouring (unit change)
    plot_unit: str = ""
    # validate exits 3 (after printing its results) when more than this fraction of samples miss the event
    max_miss_fraction: float = Field(1e-3, ge=0, le=1, strict=True, allow_inf_nan=False)


class SplitSettings(Strict):
    """``settings.splitting``: automatic domain splitting (the CLI's split option of ``ett expand``; ettcli.splitting.split)."""

    tolerance: Optional[float] = Field(None, gt=0)  # null: no splitting
    mode: Literal["relative", "absolute"] = "relative"  # relative: to each output's std; absolute: its units
    max_depth: int = Field(12, ge=1, le=40)
    max_boxes: int = Field(256, ge=1)
    k_sigma: Optional[float] = Field(None, gt=0, le=40)  # null: the smallest K with tail mass <= 1e-10
    # the outputs the tolerance applies to (null: all): a requirement on some outputs (the gate
    # crossing point) need not refine the boxes for the others, which are carried along unchecked
    outputs: Optional[list[str]] = Field(None, min_length=1)


class ExecutorSettings(Strict):
    """``settings.executor``: where the parallel work runs. ``workers: N`` starts a Dask
    LocalCluster of N processes on 127.0.0.1; null: local threads. A case file cannot name a
    scheduler (ett unpickles what it sends back): that is the CLI's scheduler option only."""

    workers: Optional[int] = Field(None, ge=1)
    scheduler: None = None  # refused when set: see _no_scheduler

    @field_validator("scheduler", mode="before")
    @classmethod
    def _no_scheduler(cls, v):
        """A case file must not choose a machine whose replies ett unpickles (that would run its code)."""
        if v is not None:
            raise ValueError(f"got {fmt_value(v)}, but a case file cannot choose the Dask scheduler (ett loads "
                             "the results it sends back); remove this key and pass `scheduler` ADDRESS")
        return v


class Settings(Strict):
    seed: int = Field(20240917, ge=0, le=MAX_SEED)  # numpy's generators take no negative seed; HDF5 stores int64
    integrator: IntegratorSettings = IntegratorSettings()
    cache: CacheSettings = CacheSettings()
    engine: EngineSettings = EngineSettings()
    propagate: PropagateSettings = PropagateSettings()
    validate_: ValidateSettings = Field(ValidateSettings(), alias="validate")
    splitting: SplitSettings = SplitSettings()
    executor: ExecutorSettings = ExecutorSettings()
    training: dict[str, Any] = {}

    model_config = ConfigDict(extra="forbid", populate_by_name=True)


# --------------------------------------------------------------------------- networks
ACTIVATIONS = ("sin", "tanh", "sigmoid", "softplus", "linear")


class NetworkSpec(Strict):
    inputs: list[Expr] = Field(min_length=1)
    hidden: list[Annotated[int, Field(ge=1)]] = Field(min_length=1)
    outputs: int = Field(ge=1)
    activation: Literal["sin", "tanh", "sigmoid", "softplus", "linear"] = "tanh"
    omega0: Optional[float] = Field(None, gt=0)
    input_bounds: Optional[list[tuple[float, float]]] = None
    weights: Optional[str] = None

    @model_validator(mode="after")
    def _check(self):
        if self.omega0 is not None and self.activation != "sin":
            raise ValueError(f"omega0 is only used by activation 'sin' (SIREN), got activation {self.activation!r}; "
                             "remove omega0 or set activation: sin")
        if self.activation == "sin" and self.omega0 is None:
            self.omega0 = 30.0
        if self.input_bounds is not None:
            if len(self.input_bounds) != len(self.inputs):
                raise ValueError(f"input_bounds has {len(self.input_bounds)} pairs for {len(self.inputs)} inputs; "
                                 "give one [min, max] per input")
            for i, (lo, hi) in enumerate(self.input_bounds):
                if not hi > lo:
                    raise ValueError(f"input_bounds[{i}] = [{lo}, {hi}] needs min < max")
                if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(hi - lo)):
                    raise ValueError(f"input_bounds[{i}] = [{lo}, {hi}]: its width overflows (the input would be "
                                     "scaled by 0); give finite bounds of a finite width")
        return self

    @property
    def n_parameters(self) -> int:
        sizes = [len(self.inputs), *self.hidden, self.outputs]
        return sum(sizes[i] * sizes[i + 1] + sizes[i + 1] for i in range(len(sizes) - 1))


# --------------------------------------------------------------------------- events
class EventSpec(Strict):
    expression: Expr
    direction: Literal["increasing", "decreasing", "any"] = "any"
    t_max: float


class FixedTimeSpec(Strict):
    time: float


class HamiltonianSpec(Strict):
    """Dynamics from a Hamiltonian: dq/dt = dH/dp, dp/dt = -dH/dq."""

    coordinates: list[str] = Field(min_length=1)
    momenta: list[str] = Field(min_length=1)
    expression: Expr

    @model_validator(mode="after")
    def _check(self):
        if len(self.coordinates) != len(self.momenta):
            raise ValueError(f"{len(self.coordinates)} coordinates but {len(self.momenta)} momenta; give one "
                             "momentum per coordinate")
        return self


class SwitchEventSpec(Strict):
    """The event is the ``occurrence``-th switch of the bang-bang control ``switch``."""

    switch: str
    occurrence: int = Field(1, ge=1)
    t_max: Optional[float] = None  # latest time to look for it (without boundary conditions; with them: refused)


class ControlSpec(Strict):
    """A bang-bang control: ``when_positive`` where the switching function is > 0, else ``when_negative``."""

    switching_function: Expr
    when_positive: Expr
    when_negative: Expr


class FreeFinalTime(Strict):
    guess: float


class BoundarySpec(Strict):
    """Initial values and a final time fixed by conditions at the final time (a TPBVP)."""

    unknowns: list[str] = Field(min_length=0)
    final_time: float | FreeFinalTime
    conditions: list[Expr] = Field(min_length=1)
    tolerance: float = Field(1e-12, gt=0)
    max_iterations: int = Field(50, ge=1)


class ExpansionSpec(Strict):
    variables: list[str] = Field(min_length=1)
    order: int = Field(ge=1, le=12)


# --------------------------------------------------------------------------- uncertainty
class NormalDist(Strict):
    distribution: Literal["normal"]
    std: float = Field(gt=0)
    mean: float = 0.0


class UniformDist(Strict):
    """Uniform on ``[low, high]`` (or ``[-half_width, half_width]``)."""

    distribution: Literal["uniform"]
    half_width: Optional[float] = Field(None, gt=0)
    low: Optional[float] = None
    high: Optional[float] = None

    @model_validator(mode="after")
    def _check(self):
        if self.half_width is not None:
            if self.low is not None or self.high is not None:
                raise ValueError("give either half_width or low/high, not both")
        else:
            if self.low is None or self.high is None:
                raise ValueError("uniform needs half_width, or both low and high")
            if not self.high > self.low:
                raise ValueError(f"uniform needs low < high, got low={self.low}, high={self.high}")
        return self

    @property
    def bounds(self) -> tuple[float, float]:
        if self.half_width is not None:
            return -self.half_width, self.half_width
        return self.low, self.high


class MomentsDist(Strict):
    distribution: Literal["moments"]
    raw: list[float] = Field(min_length=1, description="E[d], E[d^2], E[d^3], ...")

    @model_validator(mode="after")
    def _check(self):
        """Raw moments of a real distribution: ``E[d^(2k)] >= E[d^k]^2`` (Cauchy-Schwarz), so
        for ``k = 1`` a variance that is not negative."""
        m = [1.0, *self.raw]
        for k in range(1, (len(m) - 1) // 2 + 1):
            # 4 eps: the rounding of E[d^k]^2 and of the given decimal E[d^(2k)], so that an
            # exactly degenerate distribution ([a, a**2]) reaches the variance test below, which
            # names it
            if m[2 * k] - m[k] ** 2 < -4 * EPS * m[k] ** 2:
                if k == 1:
                    raise ValueError(f"raw = {self.raw}: E[d^2] = {m[2]!r} is less than E[d]^2 = {m[1] ** 2!r}, a "
                                     f"negative variance ({m[2] - m[1] ** 2:.3g}); raw lists E[d], E[d^2], ... (for "
                                     "mean m and standard deviation s: [m, m**2 + s**2, ...])")
                raise ValueError(f"raw = {self.raw}: E[d^{2 * k}] = {m[2 * k]!r} is less than E[d^{k}]^2 = "
                                 f"{m[k] ** 2!r}, which no distribution has; raw[i] is E[d^(i+1)], check the list")
        if len(m) > 2:
            var = m[2] - m[1] ** 2
            if var <= 4 * EPS * max(m[1] ** 2, m[2]):
                raise ValueError(f"raw = {self.raw}: the variance E[d^2] - E[d]^2 is 0 (a fixed value, not an "
                                 "uncertainty); drop the variable from `uncertainty` (it then stays at its nominal "
                                 "value) or give it a spread")
            _check_hankel(self.raw, m, var)
        return self


def _check_hankel(raw: list, m: list, var: float) -> None:
    """Moments of a real distribution have positive semidefinite Hankel matrices ``[E[z^(i+j)]]``
    (``z`` standardised: ``E[q(z)^2] >= 0`` for every polynomial ``q``); the pairwise test above
    is their 2 x 2 minors only, and let ``raw: [0, 1, 2, 1.5]`` (skewness 2, kurtosis 1.5 < 1 +
    skewness^2) through to a rounding error at exit 3 (a review). Central moments from raw ones
    about a far centre lose digits; the tolerance is their rounding bound (each ``E[d^n]`` to
    ``4 eps``, times the binomial sum's largest term over ``sigma^n``)."""
    import math

    import numpy as np

    K = len(m) - 1
    r = K // 2
    if r < 2:  # a 3 x 3 matrix at least: the 2 x 2 one is the variance, checked above
        return
    mean, sd = m[1], math.sqrt(var)
    z, bound = [1.0], [0.0]
    for n in range(1, 2 * r + 1):
        terms = [math.comb(n, j) * m[j] * (-mean) ** (n - j) for j in range(n + 1)]
        z.append(sum(terms) / sd**n)
        bound.append(4 * EPS * (n + 1) * max(abs(t) for t in terms) / sd**n)
    H = np.array([[z[i + j] for j in range(r + 1)] for i in range(r + 1)])
    tol = max(bound) * (r + 1) + 1e-12 * float(np.abs(H).max())
    low = float(np.linalg.eigvalsh(H).min())
    if low < -tol:
        sk, ku = z[3], z[4]
        raise ValueError(f"raw = {raw}: no distribution has these moments (their Hankel matrix of order {r + 1} has "
                         f"the negative eigenvalue {low:.3g}" + (f"; e.g. the kurtosis {ku:.4g} is below 1 + skewness^2 "
                                                                 f"= {1 + sk * sk:.4g}" if ku < 1 + sk * sk else "")
                         + "); raw[i] is E[d^(i+1)], check the list")


class MvNormalDist(Strict):
    distribution: Literal["mvnormal"]
    variables: list[str] = Field(min_length=2)
    covariance: list[list[float]]
    mean: Optional[list[float]] = None

    @model_validator(mode="after")
    def _check(self):
        n = len(self.variables)
        if len(set(self.variables)) != n:
            raise ValueError(f"variables repeat a name: {self.variables}")
        if len(self.covariance) != n or any(len(r) != n for r in self.covariance):
            raise ValueError(f"covariance must be {n}x{n} for variables {self.variables}")
        if self.mean is not None and len(self.mean) != n:
            raise ValueError(f"mean must have {n} entries")
        import numpy as np

        cov = np.asarray(self.covariance, dtype=np.float64)
        if not np.allclose(cov, cov.T, rtol=1e-12, atol=0.0):
            raise ValueError(f"covariance {self.covariance} is not symmetric; give a symmetric matrix")
        w = np.linalg.eigvalsh(cov)
        # the same test as the sampler's (ettcli.uncertainty.distributions): eigenvalues down to -1e-12 of
        # the largest are rounding of a semi-definite matrix
        if w.min() < -1e-12 * max(w.max(), 0.0) or w.max() <= 0:
            raise ValueError(f"covariance {self.covariance} is not positive semi-definite (smallest eigenvalue "
                             f"{w.min():.3g}, a negative variance along some direction); give a valid covariance")
        return self


DISTRIBUTIONS = {"normal": NormalDist, "uniform": UniformDist, "moments": MomentsDist, "mvnormal": MvNormalDist}


def _distribution_tag(v):
    """The member of :data:`Distribution` a value belongs to, by its ``distribution`` key (None: none)."""
    if isinstance(v, BaseModel):
        return type(v).__name__
    kind = v.get("distribution") if isinstance(v, dict) else None
    return DISTRIBUTIONS[kind].__name__ if isinstance(kind, str) and kind in DISTRIBUTIONS else None


#: one distribution: a union discriminated by its ``distribution`` key (the tags are the model
#: names, which error locations skip, so errors read ``uncertainty.x.std``)
Distribution = Annotated[Union[tuple(Annotated[m, Tag(m.__name__)] for m in DISTRIBUTIONS.values())],
                         Discriminator(_distribution_tag, custom_error_type="distribution_tag",
                                       custom_error_message="no known distribution")]


class UncertaintyMap(RootModel[dict[str, Distribution]]):
    """An uncertainty mapping: variable name (or an mvnormal's label) -> :data:`Distribution`."""


def validate_uncertainty(data: Any, where: str) -> dict[str, Distribution]:
    """Validate an uncertainty mapping (a case's ``uncertainty:`` or an uncertainty file).

    Keys are variable names, except for ``mvnormal`` entries whose key is a label and whose
    ``variables`` list names the variables.
    """
    if not isinstance(data, dict) or not data:
        raise InputError(where.rstrip(":"), f"expected a mapping from variable names to distributions, got "
                                            f"{fmt_value(data)}; e.g. {{x: {{distribution: normal, std: 0.01}}}}")
    # a file's location ends in ':' ("uncertainty file u.yaml:"): its keys follow after a space, not a dot
    return dict(validate_model(UncertaintyMap, data, where,
                               join=lambda w, k: f"{w} {k}" if w.endswith(":") else f"{w}.{k}").root)


# --------------------------------------------------------------------------- training
class TrajectoryData(Strict):
    """Observed time series: a CSV table (one trajectory) or an HDF5 file of arcs."""

    file: str
    time: str = "t"  # CSV column of the time
    states: Optional[dict[str, str]] = None  # state -> CSV column (default: the state's own name)
    time_offset: float = 0.0  # subtracted from the time column
    held_out: list[int] = []  # arcs kept out of training (for testing): indices in the natural order of their names


class CloningData(Strict):
    """(input -> output) pairs in an HDF5 file."""

    file: str
    inputs: str = "inputs"  # dataset (N, n_inputs)
    outputs: str = "outputs"  # dataset (N, n_outputs)
    #: how the file is made when it is missing ('ett train') or asked for ('ett generate'):
    #: {kind: collocation | bgoe | surface_distance | function, ...} (ettcli.generators.dispatch says
    #: what each is); validated by the generator of that kind
    generator: Optional[dict[str, Any]] = None

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, v):
        if isinstance(v, dict) and "generate" in v:
            raise ValueError("the key 'generate' is now 'generator' with 'kind: collocation' (the same keys "
                             "otherwise); rename it")
        return v
    groups: Optional[str] = None  # dataset (N,) naming each row's group (e.g. BGOE's 'arc'): validation holds out whole groups
    logit_outputs: list[int] = []  # output columns in (0, 1) fitted as log(y / (1 - y)) (a throttle: sigmoid of the output)


class AnchorSpec(Strict):
    """Closed-loop training's pull towards the starting network: ``weight`` times the mean over a
    flight's steps of mean((N(s) - N_start(s))^2) / ``scale``^2, on the states flown."""

    weight: float = Field(gt=0)
    scale: float = Field(gt=0)  # a difference of the network's outputs that matters


class CurvatureSpec(Strict):
    """Closed-loop training's penalty on the outcome's curvature in the start: each start ``d``
    of a step is flown with two displaced copies ``d +- offset * u * sigma`` (``u`` a random unit
    direction, ``sigma`` the uncertainty's standard deviation per variable), and the penalty is
    ``weight`` times the mean over those triplets of the sum over ``outputs`` of
    ((f(d + .) + f(d - .) - 2 f(d)) / scale)^2: the second difference of each output along ``u``,
    in units of a curvature that matters. A smooth (low-order) outcome is what a single map can
    represent; this trades some of the outcome's accuracy for that."""

    weight: float = Field(gt=0)
    offset: float = Field(gt=0)  # in standard deviations of the uncertainty, per variable
    outputs: dict[str, Annotated[float, Field(gt=0)]] = Field(min_length=1)  # output -> its scale (its unit)


class LostSpec(Strict):
    """The loss of a flight that does not reach the event (stopped, or at ``event.t_max``):
    ``penalty`` + (g / ``scale``)^2, g the event function at its last state (a pull towards it)."""

    penalty: float = Field(100.0, ge=0)
    scale: float = Field(1.0, gt=0)  # in the event function's units


class MonitorSpec(Strict):
    """Model selection on flights of the full system (heyoka, as ``validate`` flies them) every
    ``every`` steps: the network kept is the one with the largest fraction of ``flights`` for which
    ``success`` (a condition on the outputs, as in probabilities of ``ett propagate``) holds, less the fraction
    that missed the event; ties go to the lower mean terminal loss."""

    flights: int = Field(ge=1)
    seed: int = Field(ge=0, le=MAX_SEED)
    every: int = Field(ge=1)
    success: str
    # expressions of the states: a monitor flight stops (lost) where one crosses zero (a tumble,
    # before heyoka crawls into a singularity of the equations)
    stop_events: list[str] = []


class ClosedLoopSpec(Strict):
    """``training.closed_loop``: training a network on the outcome of the closed loop itself.

    Each step flies ``batch_size`` starts drawn from the case's ``uncertainty`` with RK4 of step
    ``step`` through the case's dynamics written in torch, finds each flight's event (linear
    interpolation inside the crossing step, so that it is differentiable) and descends the mean of
    ``terminal`` (an expression of the outputs at the event) + the integral of ``running`` (an
    expression of the states, definitions and networks) to the event + the anchor (+ the
    curvature penalty, over triplets of flights)."""

    init_weights: Optional[str] = None  # the network trained from (default: the paper's SIREN initialisation)
    step: float = Field(gt=0)  # RK4 step, in the case's time unit
    terminal: str
    running: Optional[str] = None
    anchor: Optional[AnchorSpec] = None
    curvature: Optional[CurvatureSpec] = None  # each start flown with two displaced copies (3x the flights)
    lost: LostSpec = LostSpec()
    stop: Optional[str] = None  # a condition on the states: a flight for which it holds is stopped, and lost
    gradient_clip: Optional[float] = Field(None, gt=0)  # the gradient's largest norm
    monitor: Optional[MonitorSpec] = None


class DaggerStage(Strict):
    """One stage of ``training.dagger``: ``rounds`` rounds, with their own seed (numpy's and
    torch's generators are seeded anew at each stage) and what the stage ends with."""

    rounds: int = Field(ge=1)
    epochs: Optional[int] = Field(None, ge=1)  # after each round's aggregation (default: training.epochs)
    seed: Optional[int] = Field(None, ge=0, le=MAX_SEED)  # default: training.seed, then settings.seed
    keep: Literal["last", "best"] = "last"  # best: the network that scored best on the monitor flights


class DaggerMonitor(Strict):
    """Flights of the full system (heyoka) that score a DAgger network before each round and
    after the last: the fraction of ``flights`` for which ``success`` (a condition on the
    outputs) holds, less the fraction that missed the event."""

    flights: int = Field(ge=1)
    seed: int = Field(ge=0, le=MAX_SEED)
    success: str


class DaggerSpec(Strict):
    """``training.dagger``: DAgger (Ross, Gordon & Bagnell 2011) for a network closing the loop.

    Each round flies the current network from ``flights`` starts drawn uniformly in the
    ``initial`` box of ``labels_from``'s collocation generator (the box the optimal-control data
    came from), records the state every ``record_every`` until the event, ``event.t_max`` or a
    ``stop_events`` zero, keeps the recorded states where ``label_if`` holds, solves the
    optimal-control problem of ``labels_from`` from ``labels`` of them, adds every node of the
    solutions to the pairs and trains on the aggregate."""

    labels_from: str  # the case (relative to this case) whose training.data.generator (collocation) labels states
    init_weights: Optional[str] = None  # start from this network (default: the SIREN initialisation, then first_epochs)
    first_epochs: int = Field(0, ge=0)  # epochs on the base pairs before the first round (not with init_weights)
    first_learning_rate: Optional[LearningRate] = None  # default: training.learning_rate
    first_lr_decay: float = Field(1.0, gt=0, le=1)
    flights: int = Field(ge=1)  # closed-loop flights per round
    record_every: float = Field(gt=0)  # in the case's time unit
    tolerance: float = Field(1e-10, gt=0, lt=1)  # heyoka's, for the recorded flights
    labels: int = Field(ge=1)  # optimal-control problems solved per round (fewer if fewer states were kept)
    label_if: Optional[str] = None  # a condition on the states and parameters: states the problem can start from
    stop_events: list[str] = []  # expressions of the states: a flight stops where one crosses zero (a tumble)
    stages: list[DaggerStage] = Field(min_length=1)
    monitor: Optional[DaggerMonitor] = None


class TrainingSpec(Strict):
    """A case's ``training:`` block merged over ``configs/defaults.yaml``'s ``training:``
    (which holds every default: the numbers live in one place)."""

    mode: Literal["trajectory", "cloning", "closed_loop", "dagger"]
    network: Optional[str] = None  # default: the case's only network (a trajectory fit of `parameters`: if the dynamics use it)
    parameters: list[str] = []  # physical parameters fitted too (trajectory mode)
    data: Optional[dict[str, Any]] = None  # trajectory and cloning modes: the data trained on
    closed_loop: Optional[dict[str, Any]] = None  # closed_loop mode: ClosedLoopSpec
    dagger: Optional[dict[str, Any]] = None  # dagger mode: DaggerSpec
    epochs: int = Field(ge=1)
    batch_size: int = Field(ge=1)
    learning_rate: LearningRate
    lr_decay: float = Field(gt=0, le=1)  # multiplies the learning rate after every epoch
    validation_fraction: float = Field(ge=0, lt=1)
    seed: Optional[int] = Field(None, ge=0, le=MAX_SEED)  # default: settings.seed
    gradient: Literal["auto", "forward", "adjoint"]
    tolerance: Optional[float] = Field(None, gt=0, lt=1)  # default: settings.integrator.tolerance
    checkpoint_every: int = Field(ge=1)
    loss_scale: Optional[dict[str, Annotated[float, Field(gt=0)]]] = None  # per-state divisor of the residuals
    init_scale: float = Field(gt=0)  # multiplies the initial weights of the last layer

    @model_validator(mode="after")
    def _mode_keys(self):
        if self.mode == "closed_loop":
            if self.data is not None:
                raise ValueError("closed_loop mode trains on flights of the case, not on data: remove 'data' (the "
                                 "flights are set under 'closed_loop')")
            if self.closed_loop is None:
                raise ValueError("closed_loop mode needs a 'closed_loop' block (step, terminal, ...; see "
                                 "docs/case-format.md)")
        else:
            if self.data is None:
                raise ValueError(f"{self.mode} mode needs 'data' (the file trained on)"
                                 + (": the base pairs the rounds add to" if self.mode == "dagger" else ""))
            if self.closed_loop is not None:
                raise ValueError(f"'closed_loop' is closed_loop mode's block; {self.mode} mode does not use it: "
                                 "remove it, or set mode: closed_loop")
        if self.mode == "dagger" and self.dagger is None:
            raise ValueError("dagger mode needs a 'dagger' block (labels_from, flights, record_every, labels, "
                             "stages; see docs/case-format.md)")
        if self.mode != "dagger" and self.dagger is not None:
            raise ValueError(f"'dagger' is dagger mode's block; {self.mode} mode does not use it: remove it, or "
                             "set mode: dagger")
        return self

    def data_model(self, where: str):
        model = TrajectoryData if self.mode == "trajectory" else CloningData
        return validate_model(model, self.data, f"{where}.data")

    def closed_loop_model(self, where: str) -> ClosedLoopSpec:
        return validate_model(ClosedLoopSpec, self.closed_loop, f"{where}.closed_loop")

    def dagger_model(self, where: str) -> DaggerSpec:
        return validate_model(DaggerSpec, self.dagger, f"{where}.dagger")


# --------------------------------------------------------------------------- gravity
class GravitySpec(Strict):
    """A gravity field defined as named expressions (``kind: mascons``: point masses from a
    CSV file); see ettcli.model.gravity and docs/case-format.md."""

    kind: Literal["mascons"]
    file: str  # CSV: a header row, then x, y, z, GM (the case's units)
    position: list[Expr] = Field(min_length=3, max_length=3)  # the field point
    acceleration: list[str] = Field(min_length=3, max_length=3)  # names given to g = grad U
    potential: Optional[str] = None  # name given to U = sum GM_k / |r - r_k| (> 0)

    @property
    def names(self) -> list[str]:
        """The names the block defines: the acceleration's three, then the potential's."""
        return list(self.acceleration) + ([self.potential] if self.potential is not None else [])


# --------------------------------------------------------------------------- case
def _event_tag(v):
    """The member of :data:`EventUnion` a value belongs to: ``{time}``, ``{switch}`` or else an
    event function (None for a value that is not a mapping)."""
    if isinstance(v, BaseModel):
        return type(v).__name__
    if not isinstance(v, dict):
        return None
    return "FixedTimeSpec" if "time" in v else "SwitchEventSpec" if "switch" in v else "EventSpec"


#: a case's ``event``: a union discriminated by its keys
EventUnion = Annotated[Union[Annotated[EventSpec, Tag("EventSpec")], Annotated[FixedTimeSpec, Tag("FixedTimeSpec")],
                             Annotated[SwitchEventSpec, Tag("SwitchEventSpec")]],
                       Discriminator(_event_tag, custom_error_type="event_tag", custom_error_message="not an event")]


class Case(Strict):
    """A case file. See ``docs/case-format.md`` for the meaning of every key."""

    name: str = Field(min_length=1)
    description: str = ""
    units: dict[str, str] = {}  # documentation: the unit of each state, parameter and t
    state: list[str] = Field(min_length=1)
    parameters: dict[str, float] = {}
    definitions: dict[str, Expr] = {}
    gravity: Optional[GravitySpec] = None
    dynamics: Optional[dict[str, Expr]] = None
    hamiltonian: Optional[HamiltonianSpec] = None
    initial_state: dict[str, float]
    t0: float = 0.0
    networks: dict[str, NetworkSpec] = {}
    controls: dict[str, ControlSpec] = {}
    boundary_conditions: Optional[BoundarySpec] = None
    event: EventUnion
    expansion: ExpansionSpec
    outputs: Optional[list[str]] = Field(None, min_length=1)
    uncertainty: Optional[dict[str, Distribution]] = None
    training: Optional[dict[str, Any]] = None  # validated by ettcli.io.case.training_spec
    settings: dict[str, Any] = {}

    @model_validator(mode="before")
    @classmethod
    def _check_uncertainty(cls, data, info: ValidationInfo):
        """An empty or non-mapping ``uncertainty:`` is refused with the example of a mapping."""
        where = (info.context or {}).get("where", "")
        if isinstance(data, dict) and data.get("uncertainty") is not None:
            unc = data["uncertainty"]
            if not isinstance(unc, dict) or not unc:
                raise InputError(_join(where, "uncertainty"), f"expected a mapping from variable names to "
                                                              f"distributions, got {fmt_value(unc)}; e.g. "
                                                              "{x: {distribution: normal, std: 0.01}}")
        return data

    @property
    def is_event(self) -> bool:
        return isinstance(self.event, (EventSpec, SwitchEventSpec))


# --------------------------------------------------------------------------- errors
def _join(where: str, key: str) -> str:
    """``'file.yaml: a.b'`` + ``'c'`` -> ``'file.yaml: a.b.c'``."""
    if not where:
        return key
    if where.endswith(":"):
        return f"{where} {key}"
    return f"{where}.{key}"


_TYPE_TAGS = {"float", "int", "str", "bool"}


def _loc_text(loc) -> str:
    out = ""
    for i, p in enumerate(loc):
        if i and isinstance(p, str) and (p in _TYPE_TAGS or p in _model_names()):
            continue  # pydantic names the member of a union (final_time.float); not a YAML key
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out


def _allowed_keys(model: type[BaseModel], loc) -> list[str] | None:
    """The keys allowed at ``loc`` (the parent of an unknown key) inside ``model``; a union's
    tag in ``loc`` (a model name) selects its member."""
    by_name = _models_by_name()
    cur: Any = model
    for i, p in enumerate(loc):
        if i and isinstance(p, str) and p in by_name:
            cur = by_name[p]
            continue
        cur = _step(cur, p)
        if cur is None:
            return None
    m = cur if isinstance(cur, type) and issubclass(cur, BaseModel) else _model_in(cur)
    if m is None or issubclass(m, RootModel):
        return None
    return [f.alias or n for n, f in m.model_fields.items()]


def _step(ann, p):
    """The annotation one location step ``p`` (a key or an index) below ``ann``, or None."""
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is Annotated:
        return _step(args[0], p)
    if origin in (Union, types.UnionType):
        return next((r for a in args if a is not type(None) for r in [_step(a, p)] if r is not None), None)
    if origin is dict:
        return args[1]
    if origin is list:
        return args[0] if isinstance(p, int) else None
    if isinstance(ann, type) and issubclass(ann, RootModel):
        return _step(ann.model_fields["root"].annotation, p)
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        field = ann.model_fields.get(p) or next((f for f in ann.model_fields.values() if f.alias == p), None)
        return None if field is None else field.annotation
    return None


def _model_in(annotation):
    import typing

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        m = _model_in(arg)
        if m is not None:
            return m
    return None


def _model_names() -> set[str]:
    """The names of every case-file model (union tags in error locations are these)."""
    return set(_models_by_name())


def _models_by_name() -> dict[str, type]:
    """``{name: model}`` of every case-file model."""
    out, todo = {}, [Strict]
    while todo:
        c = todo.pop()
        out[c.__name__] = c
        todo.extend(c.__subclasses__())
    return out


def _find_bool(ann, value, loc=()):
    """``(loc, 'an integer' | 'a number')`` for the first YAML boolean in ``value`` where the
    annotation ``ann`` wants a number, or None. pydantic's lax mode would read ``true`` as 1."""
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is Annotated:
        return _find_bool(args[0], value, loc)
    if origin in (Union, types.UnionType):
        if isinstance(value, bool) and any(a is bool or a is Any for a in args):
            return None
        for a in args:
            hit = None if a is type(None) else _find_bool(a, value, loc)
            if hit is not None:
                return hit
        return None
    if isinstance(value, bool):
        return (loc, "an integer" if ann is int else "a number") if ann in (int, float) else None
    if isinstance(ann, type) and issubclass(ann, RootModel):
        return _find_bool(ann.model_fields["root"].annotation, value, loc)
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        if isinstance(value, dict):
            for k, v in value.items():
                f = ann.model_fields.get(k) or next((f for f in ann.model_fields.values() if f.alias == k), None)
                hit = None if f is None else _find_bool(f.annotation, v, loc + (k,))
                if hit is not None:
                    return hit
        return None
    if origin is list and isinstance(value, list):
        for i, v in enumerate(value):
            hit = _find_bool(args[0], v, loc + (i,))
            if hit is not None:
                return hit
    if origin is tuple and isinstance(value, (list, tuple)):
        for i, (a, v) in enumerate(zip(args, value)):
            hit = None if a is Ellipsis else _find_bool(a, v, loc + (i,))
            if hit is not None:
                return hit
    if origin is dict and isinstance(value, dict):
        for k, v in value.items():
            hit = _find_bool(args[1], v, loc + (k,))
            if hit is not None:
                return hit
    return None


def validate_model(model: type[BaseModel], data: Any, where: str, context: dict | None = None, join=None):
    """``model.model_validate(data)`` with errors turned into one-line :class:`InputError` s.

    Booleans are refused where a number is expected (``order: true`` is not order 1), and
    non-finite numbers (``.inf``, ``.nan``) everywhere.
    """
    join = join or _join
    hit = _find_bool(model, data)
    if hit is not None:
        loc, kind = hit
        value = data
        for p in loc:
            value = value[p]
        raise InputError(join(where, _loc_text(loc)), f"expected {kind}, got {str(value).lower()} (YAML reads true, "
                                                       f"false, yes, no, on and off as booleans); write {kind}")
    try:
        return model.model_validate(data, context=context)
    except pydantic.ValidationError as exc:
        errs = exc.errors(include_url=False)
    raise_all([_input_error(model, where, err, errs, join) for err in errs])


def _input_error(model: type[BaseModel], where: str, err: dict, errs: list, join=None) -> InputError:
    """One pydantic error as an :class:`InputError` naming its YAML path, the value and the fix
    (``errs``: all the errors, to pick the union member that got furthest)."""
    tag = next((i for i, p in enumerate(err["loc"]) if i and isinstance(p, str)
                and (p in _TYPE_TAGS or p in _model_names())), None)
    if tag is not None:  # a union: report the member that got furthest (final_time.guess, not "not a number")
        same = [e for e in errs if e["loc"][:tag] == err["loc"][:tag]]
        if len({e["loc"][tag] if len(e["loc"]) > tag else None for e in same}) > 1:  # not one tagged member
            err = max(same, key=lambda e: len(e["loc"]))
    join = join or _join
    loc = err["loc"]
    path = join(where, _loc_text(loc)) if loc else where
    typ = err["type"]
    value = err.get("input")
    if typ == "distribution_tag":
        if isinstance(value, dict) and "distribution" in value:
            return InputError(f"{path}.distribution", f"unknown distribution {value['distribution']!r}; use one of "
                                                      f"{', '.join(DISTRIBUTIONS)}")
        return InputError(path, f"expected a mapping with a 'distribution' key ({'|'.join(DISTRIBUTIONS)}), "
                                f"got {fmt_value(value)}")
    if typ == "event_tag":
        return InputError(path, f"expected a mapping {{expression, direction, t_max}} or {{time}}, got "
                                f"{fmt_value(value)}")
    if typ == "missing":
        return InputError(path, "missing required key; add it (see docs/case-format.md)")
    if typ == "extra_forbidden":
        allowed = _allowed_keys(model, loc[:-1])
        hint = f"; allowed keys here: {', '.join(allowed)}" if allowed else ""
        best = difflib.get_close_matches(str(loc[-1]), allowed or [], n=1)
        if best:
            hint += f"; did you mean {best[0]!r}?"
        return InputError(path, f"unknown key{hint}")
    if typ == "finite_number":  # loc may end in a union member's type name ('float')
        loc = tuple(p for p in loc if p not in ("float", "int"))
        path = join(where, _loc_text(loc)) if loc else where
        return InputError(path, f"must be a finite number, got {fmt_value(err.get('input'))}; .inf and .nan are "
                                "not values ett can compute with, give a finite value")
    msg = err["msg"]
    if msg.startswith("Value error, "):
        return InputError(path, msg[len("Value error, "):])
    fix = _FIXES.get(typ, "")
    return InputError(path, f"{msg[0].lower() + msg[1:]}; got {fmt_value(err.get('input'))}{fix}")


# the fix appended to pydantic's message, by error type
_FIXES = {
    "float_parsing": "; write a plain number such as 0.01",
    "float_type": "; write a plain number such as 0.01",
    "int_parsing": "; write a whole number such as 4",
    "int_type": "; write a whole number such as 4",
    "int_from_float": "; write a whole number such as 4",
}
