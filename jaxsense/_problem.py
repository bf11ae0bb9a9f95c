"""The problem as immutable pytrees: process, sensors, solver settings, scenario.

Arrays (coefficients, positions, gains) are leaves, so they can be differentiated and
vmapped; whatever fixes a shape (mesh size, quadrature order, number of saves, horizon,
policy kind) is static. Every constructor validates its inputs and raises a `ValueError`
that names the parameter, its value and what is allowed. Defaults are the paper's
section-4 values; where the paper is silent the choice is documented in
`docs/reproduction.md`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from . import _integrators as integrators
from ._checks import (
    StaticFunction,
    check_memory,
    check_scalar,
    float_leaf,
    is_concrete,
    require_float64,
)
from ._defaults import FILTER_NOISE_STEP, LIBRARY, NOISE_STEPS
from ._defaults import NOISE_METHODS as _NOISE_METHOD_NAMES
from ._defaults import SOLVERS as _SOLVER_NAMES
from ._fem import Mesh
from ._guidance import (
    AbstractContinuousGuidance,
    AbstractGuidance,
    AbstractSwitchedGuidance,
    FixedGuidance,
)
from ._observers import AbstractObserver, AveragedOutputs, DistributedOutputs
from ._rules import check_sensor_centres
from ._sensors import AbstractShape, QuarticNoiseProfile, SmoothedBox
from ._space import AbstractMotion, AbstractSensors, AbstractSpace, Kinematic, fill_defaults
from .results import result_code  # noqa: F401  (re-exported: its old home)

_SOLVER_CLASSES = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,
}
# Fixed-step exponential methods (jaxsense.ExponentialRK, LawsonRK): solver class and its method.
_FIXED_STEP = {
    "etdrk4": ("ExponentialRK", "krogstad"),
    # The same method in the eigenvectors of M^-1 A (`SolverSettings`, `_simulate`).
    "eigen": ("DiagonalExponentialRK", "krogstad"),
    "lawson4": ("LawsonRK", "rk4"),
    "lawson3": ("LawsonRK", "rk3"),
}
SOLVERS = tuple(_FIXED_STEP) + tuple(_SOLVER_CLASSES)
assert SOLVERS == _SOLVER_NAMES, "jaxsense._defaults.SOLVERS lists the same solvers"
# Unknowns up to which the exponential methods' dense phi matrices are allowed (each is
# n^2 floats; about 15 are alive at once: 0.5 GB at this limit).
FIXED_STEP_LIMIT = 2048
# Unknowns up to which the dense M^-1 A is faster for the adaptive solvers: at n = 80 the
# two are equal within noise, from n = 160 on banded is clearly faster
# (benchmarks/README.md, "Cost against n"). `SolverSettings.banded` overrides it.
DENSE_LIMIT = 120
# The tightest relative tolerance accepted: ~50 float64 epsilons (2.2e-16 each), the most an
# error estimate built from differences of stage values can resolve.
RTOL_FLOOR = 1e-14


def paper_initial_condition(xi: Array) -> Array:
    """`x(0, xi) = sin(pi xi / l) exp(-7 xi^2)` with `l = 1` (Figure 4.1).

    Arguments:
        xi: positions, any shape, in units of length.

    Returns:
        `x(0, xi)`, same shape as `xi`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> [round(x, 6) for x in js.paper_initial_condition(jnp.array([0.0, 0.5])).tolist()]
        [0.0, 0.173774]
        >>> js.interpolate(js.Mesh(8), js.paper_initial_condition).shape  # its Galerkin X(0)
        (7,)
    """
    return jnp.sin(jnp.pi * xi) * jnp.exp(-7.0 * xi**2)


def zero_field(xi: Array) -> Array:
    """`xhat(0, xi) = 0`, the paper's initial estimate.

    Arguments:
        xi: positions, any shape, in units of length.

    Returns:
        Zeros of the shape and dtype of `xi`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> js.zero_field(jnp.array([0.25, 0.5])).tolist()
        [0.0, 0.0]
    """
    return jnp.zeros_like(xi)


def _concrete(value) -> np.ndarray | None:
    return np.asarray(value) if is_concrete(value) else None


class PiecewiseLinear(eqx.Module):
    """A field on `[0, length]` by its values at `k` equally spaced knots, ends included.

    Between the knots the field is linear (`jnp.interp`): with `k = n_elements + 1` the
    values are those of the mesh's nodes, the field a P1 function of the mesh; with a few
    knots it is a low-dimensional profile. `values` is an array leaf, so `jax.grad` and
    `jax.vmap` go through it. It is accepted wherever the line's `Process` takes a field
    of position: a coefficient (`a1`, `a2`, `a3`) or an initial field (as an initial
    field, only its values at the interior nodes enter: the ends are held at 0).

    Arguments:
        values (ArrayLike): the values at the knots `i length / (k - 1)`, `i = 0 ... k-1`,
            shape `(k,)`, `k >= 2`, finite.
        length (float): the domain length the knots span, `> 0` (default
            `LIBRARY["length"]` = 1); must equal the scenario's `Mesh.length`.

    Returns:
        (PiecewiseLinear): a pytree whose `values` are a float leaf; calling it at an
            array of positions gives the field there (constant beyond the ends).

    Raises:
        ValueError: if `values` is not a 1-D array of at least two finite values, or
            `length` not a finite value `> 0`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> profile = js.PiecewiseLinear([1.0, 3.0, 2.0])  # knots 0, 0.5, 1
        >>> profile(jnp.array([0.25, 0.5, 0.75])).tolist()
        [2.0, 3.0, 2.5]
        >>> process = js.Process(diffusion=js.PiecewiseLinear([5e-3, 1e-2]))
        >>> js.PiecewiseLinear([1.0])
        Traceback (most recent call last):
        ...
        ValueError: values=[1.0] is invalid: need a 1-D array of at least two knot values
    """

    values: Float[ArrayLike, " k"]
    length: float = eqx.field(static=True)

    def __init__(self, values, length: float = LIBRARY["length"]):
        v = _concrete(values)
        if v is not None:
            shown = v.tolist() if v.dtype.kind in "biuf" else values
            if v.ndim != 1 or v.shape[0] < 2:
                raise ValueError(
                    f"values={shown!r} is invalid: need a 1-D array of at least two knot values"
                )
            if v.dtype.kind not in "biuf" or not np.all(np.isfinite(v)):
                raise ValueError(f"values={shown!r} is invalid: every value must be finite")
        if not isinstance(length, int | float | np.integer | np.floating) or not (
            np.isfinite(length) and length > 0
        ):
            raise ValueError(f"length={length!r} is invalid: need a finite value > 0")
        self.values = float_leaf(values)
        self.length = float(length)

    def knots(self) -> Float[Array, " k"]:
        """The knots `i length / (k - 1)`."""
        return jnp.linspace(0.0, self.length, jnp.shape(self.values)[-1])

    def __call__(self, xi: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        return jnp.interp(jnp.asarray(xi), self.knots(), jnp.asarray(self.values))


def _is_field(value) -> bool:
    return callable(value) and not isinstance(value, jax.Array | np.ndarray)


def _coefficient(value):
    """Converter of a coefficient: a scalar (a float leaf, as always), or a field of
    position (a module such as `PiecewiseLinear` stays as it is, with its leaves; a plain
    function becomes a leafless `StaticFunction`)."""
    if isinstance(value, eqx.Module) and callable(value):
        return value
    if _is_field(value):
        return StaticFunction(value)
    return float_leaf(value)


def _field(name: str, *, of: str = "xi"):
    def convert(value):
        if isinstance(value, eqx.Module) and callable(value):
            return value
        if _is_field(value):
            return StaticFunction(value)
        if value is None and name == "source":
            return None
        arrays = " or PiecewiseLinear(values) for values at equally spaced points"
        raise ValueError(
            f"{name}={value!r} is invalid: need a function of {of}"
            + (" or None" if name == "source" else arrays)
        )

    return convert


def coefficient_values(coefficient, points: Float[Array, "..."]):
    """A coefficient at `points`: the scalar itself (a constant), or the field evaluated
    there, broadcast to the shape of `points`."""
    if callable(coefficient):
        return jnp.broadcast_to(jnp.asarray(coefficient(points), points.dtype), points.shape)
    return coefficient


_COEFFICIENTS = (("diffusion", "a1"), ("advection", "a2"), ("decay", "a3"))


class Process(eqx.Module):
    """`x_t = (a1 x_xi)_xi - a2 x_xi - a3 x + f(xi, t)` on `[0, l]`, `x = 0` at both ends (2.1).

    `a2 > 0` transports the field towards `xi = l`. The model is nondimensional: lengths in
    units of the domain, times in the paper's time units. With constant coefficients (the
    paper's, the default) the diffusion term is the paper's `a1 x_xixi`; a diffusivity that
    varies with position enters in divergence form, `(a1(xi) x_xi)_xi`, the flux form of
    heterogeneous media. The known input `b2 u` of (2.1) is `source`, a function
    `f(xi, t)`: it drives the true state, the nominal process (3.9) and the estimate
    (3.1) alike, so the error does not see it. The paper's study has none.

    Each coefficient is a scalar (a float leaf, as in the paper), a function of an array
    of positions, or a `PiecewiseLinear` (values at equally spaced points: nodal values,
    array leaves that `jax.grad` and `jax.vmap` go through). Varying coefficients are
    assembled by the mesh's composite Gauss rule (`Mesh.quadrature_order`), which keeps
    the P1 element's second order in the L2 error (`docs/guide/line.md`, "Coefficients that
    vary"). Plain functions are static, like the initial fields.

    The fields, which are also the constructor's arguments (in this order):

    Attributes:
        diffusion: `a1 > 0`, the diffusivity (default `LIBRARY["diffusion"]` = 5e-3).
        advection: `a2`, the transport speed (default `LIBRARY["advection"]` = 0.15).
        decay: `a3`, the decay rate (default `LIBRARY["decay"]` = 3e-3).
        initial_condition: `x(0, xi)`, a function of an array of `xi` or a
            `PiecewiseLinear` (default `paper_initial_condition`, Figure 4.1).
        initial_estimate: `xhat(0, xi)`, likewise (default `zero_field`).
        source: the known input `f(xi, t) = b2(xi) u(t)`, a function of an array of
            positions and a time returning the values there, or `None` (default: none).

    Returns:
        (Process): a pytree whose scalar coefficients are float leaves (differentiable);
            `constant_coefficients` says whether all three are scalars.

    Raises:
        ValueError: if a coefficient is not a finite scalar (or `diffusion` not `> 0`), a
            function or a `PiecewiseLinear` (whose values for `diffusion` must be `> 0`),
            an initial field not a function or a `PiecewiseLinear`, or `source` not a
            function or `None`. A function's values are checked where the scenario's mesh
            samples them (`Scenario`).

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> process = js.Process(advection=0.0)
        >>> float(process.diffusion), float(process.advection)
        (0.005, 0.0)
        >>> river = js.Process(advection=lambda xi: 0.1 + 0.1 * xi,
        ...                    source=lambda xi, t: jnp.exp(-50 * (xi - 0.3) ** 2))
        >>> river.constant_coefficients
        False
        >>> js.Process(diffusion=-1.0)
        Traceback (most recent call last):
        ...
        ValueError: diffusion (a1)=-1.0 is invalid: need a finite scalar > 0
    """

    diffusion: Float[ArrayLike, ""] | Callable = eqx.field(
        default=LIBRARY["diffusion"], converter=_coefficient
    )
    advection: Float[ArrayLike, ""] | Callable = eqx.field(
        default=LIBRARY["advection"], converter=_coefficient
    )
    decay: Float[ArrayLike, ""] | Callable = eqx.field(
        default=LIBRARY["decay"], converter=_coefficient
    )
    initial_condition: Callable[[Array], Array] = eqx.field(
        default=paper_initial_condition, converter=_field("initial_condition")
    )
    initial_estimate: Callable[[Array], Array] = eqx.field(
        default=zero_field, converter=_field("initial_estimate")
    )
    source: Callable[[Array, Array], Array] | None = eqx.field(
        default=None, converter=_field("source", of="(xi, t)")
    )

    def __check_init__(self):
        for name, label in _COEFFICIENTS:
            value = getattr(self, name)
            if isinstance(value, PiecewiseLinear):
                v = _concrete(value.values)
                if name == "diffusion" and v is not None and not np.all(v > 0):
                    raise ValueError(
                        f"diffusion (a1)=PiecewiseLinear({v.tolist()}) is invalid: need every "
                        "value > 0"
                    )
            elif not callable(value):
                v = _concrete(value)
                if v is not None and v.ndim != 0:
                    raise ValueError(
                        f"{name} ({label})={v.tolist()!r} is invalid: need a finite scalar, a "
                        "function of xi or PiecewiseLinear(values) (an array of values at "
                        "equally spaced points)"
                    )
                check_scalar(f"{name} ({label})", value, positive=name == "diffusion")

    @property
    def constant_coefficients(self) -> bool:
        """Whether `a1`, `a2` and `a3` are all scalars (the paper's case)."""
        return not any(callable(getattr(self, name)) for name, _ in _COEFFICIENTS)


class Sensors(AbstractSensors):
    """`m` sensors: centres `s_k`, output shaping `c` and noise shaping `d` (section 2.1).

    `active` marks the slots that exist: an inactive slot neither senses nor moves, so
    scenarios with different sensor counts can be padded to one shape and vmapped.

    Arguments:
        positions (ArrayLike): the centres `s_k`, shape `(m,)`, in units of length on
            `[0, l]`; each support `[s_k - dxi, s_k + dxi]` must lie inside the domain (checked by
            `Scenario`).
        shape (AbstractShape | None): the output shaping `c(xi; s)`, an `AbstractShape` (default
            `SmoothedBox(half_width)`).
        noise_shape (AbstractShape | None): the noise shaping `d(xi; s)` (default
            `QuarticNoiseProfile(half_width)`); its half-width must equal `shape`'s.
        half_width (float | None): the support half-width `dxi` of both default shapes (default
            `LIBRARY["half_width"]` = 0.1 = l/10); give it or the shapes, not both.
        active (ArrayLike | None): one flag per slot, shape `(m,)` (default: all `True`).

    Returns:
        (Sensors): a pytree with `positions` (float, `(m,)`), `active` (bool,
            `(m,)`), `shape`, `noise_shape`; `count` is `m`.

    Raises:
        ValueError: if float64 is off (`jax_enable_x64`); if `positions` is not 1-D, is
            empty or not finite; if `active` has another shape or no `True`; if
            `half_width` is given with a shape or is not `> 0`; if a shape is not an
            `AbstractShape`, or the two half-widths differ.

    Examples:
        >>> import jaxsense as js
        >>> sensors = js.Sensors([0.3, 0.7])
        >>> sensors.count, sensors.positions.tolist()
        (2, [0.3, 0.7])
        >>> float(js.Sensors([0.5], half_width=0.05).shape.half_width)
        0.05
        >>> js.Sensors([])
        Traceback (most recent call last):
        ...
        ValueError: positions=[] is invalid: need at least one sensor
    """

    positions: Float[Array, " m"]
    active: Bool[Array, " m"]
    shape: AbstractShape = SmoothedBox()
    noise_shape: AbstractShape = QuarticNoiseProfile()

    def __init__(self, positions, shape=None, noise_shape=None, *, half_width=None, active=None):
        require_float64("Sensors")
        if half_width is not None and (shape is not None or noise_shape is not None):
            raise ValueError("half_width is given twice: pass it or the shapes, not both")
        if half_width is not None:
            check_scalar("half_width", half_width, positive=True)
        hw = LIBRARY["half_width"] if half_width is None else half_width
        self.shape = SmoothedBox(hw) if shape is None else shape
        self.noise_shape = QuarticNoiseProfile(hw) if noise_shape is None else noise_shape
        p = _concrete(positions)
        if p is not None:
            if p.ndim != 1:
                raise ValueError(
                    f"positions has shape {p.shape}: need a 1-D list of sensor centres"
                )
            if p.size == 0:
                raise ValueError("positions=[] is invalid: need at least one sensor")
            if not np.all(np.isfinite(p)):
                raise ValueError(f"positions={p.tolist()} is invalid: every value must be finite")
        self.positions = jnp.asarray(positions, dtype=float)
        if active is None:
            self.active = jnp.ones(self.positions.shape, dtype=bool)
        else:
            a = _concrete(active)
            if a is not None:
                if a.shape != self.positions.shape:
                    raise ValueError(
                        f"active has shape {a.shape}: need one flag per sensor slot, shape "
                        f"{self.positions.shape}"
                    )
                if not a.any():
                    raise ValueError("active has no True entry: need at least one sensor")
            self.active = jnp.asarray(active, dtype=bool)

    def __check_init__(self):
        for name in ("shape", "noise_shape"):
            if not isinstance(getattr(self, name), AbstractShape):
                raise ValueError(
                    f"{name}={getattr(self, name)!r} is invalid: need an AbstractShape"
                )
        a, b = _concrete(self.shape.half_width), _concrete(self.noise_shape.half_width)
        if a is not None and b is not None and not np.allclose(a, b):
            raise ValueError(
                f"noise_shape.half_width={float(b)} differs from shape.half_width={float(a)}: "
                "c and d must share the sensor support"
            )

    @property
    def count(self) -> int:
        return self.positions.shape[0]

    def complete(self, parts: dict) -> dict:
        """The line's defaults (`jaxsense._defaults.LIBRARY`) for the parts left out."""
        defaults = dict(
            process=Process,
            mesh=lambda: Mesh(LIBRARY["elements"]),
            policy=FixedGuidance,
            t_final=lambda: LIBRARY["t_final"],
            num_saves=lambda: LIBRARY["saves"],
            solver=SolverSettings,
            motion=Kinematic,
        )
        return fill_defaults(parts, defaults)

    def check_scenario(self, scenario: Scenario) -> None:
        check_line_scenario(scenario)

    def check_memory(self, scenario: Scenario) -> None:
        check_line_memory(scenario)


def uniform_field(xi: Array) -> Array:
    """`b1(xi) = 1`: the process noise acts uniformly on the domain."""
    return jnp.ones_like(xi)


NOISE_METHODS = _NOISE_METHOD_NAMES  # Noise.method: the SDE step of a noisy line run


class Noise(eqx.Module):
    """Process and measurement noise, zero-mean Gaussian and white in time (2.1), (2.2).

    The true state is driven by `b1(xi) w(t)` with `E[w(t) w(t')] = q delta(t - t')`, and
    each sensor's output by `d(xi; s_k) v_k(t)`, independent channels with
    `E[v_k(t) v_k(t')] = r delta(t - t')`. The coupled system becomes an SDE with additive
    noise, integrated with the fixed step `time_step` (see `simulate`).

    Case 1 needs the output error at an instant; white noise has no pointwise value, so a
    sensor reports its output averaged over the last `sample_window` seconds:
    `v_k(t_k) = (V_k(t_k) - V_k(t_k - window)) / window` from the same Brownian path that
    drives the observer (variance `r / window`).

    The fields, which are also the constructor's arguments (in this order):

    Attributes:
        process_intensity: `q >= 0` (default `LIBRARY["process_noise"]` = 1e-3).
        measurement_intensity: `r >= 0` (default `LIBRARY["measurement_noise"]` = 1e-3).
        process_shape: `b1(xi)`, a function of `xi` (default `uniform_field`, 1).
        time_step: the SDE solver's fixed step, in time units, `> 0`; not given (None),
            the method's (`_defaults.NOISE_STEPS`: 0.025, the noise-free `dt`, for
            `"exponential"`; 0.005 for `"shark"`); `t_final` must be a whole multiple of it.
        sample_window: Case 1's averaging window, in time units (default
            `LIBRARY["sample_window"]` = 0.05), a whole multiple of `time_step`.
        method: the SDE step, `"exponential"` (the default, `LIBRARY["noise_method"]`:
            `StochasticExponentialRK2`, exact in the stiff linear part and in the process
            noise's law, weak order one in the measurement noise; stable at the
            noise-free step) or `"shark"` (GeneralShARK, strong order 1.5 for additive
            noise, explicit: it needs the smaller step).
        filter_time_step: the step of the averaged outputs' filters
            (`ExponentialEulerMaruyama`, weak order one), `> 0`; not given (None):
            `time_step` where that is given, else `_defaults.FILTER_NOISE_STEP` = 0.005.

    Returns:
        (Noise): a pytree: the intensities are float leaves, the steps are static.

    Raises:
        ValueError: if an intensity is negative or not finite, `process_shape` is not
            callable, `time_step` or `sample_window` is not a finite value `> 0`, or the
            window is not a whole multiple of the step.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> noisy = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                     num_saves=3, noise=js.Noise(measurement_intensity=1e-4))
        >>> js.simulate(noisy, jax.random.key(0)).error_norms.shape
        (3,)
        >>> js.simulate(noisy, jax.random.key(0)).num_steps.item()  # 0.5 / 0.025 steps
        20
        >>> js.Noise(method="shark").time_step
        0.005
        >>> js.Noise().filter_time_step, js.Noise(time_step=0.01).filter_time_step
        (0.005, 0.01)
        >>> js.Noise(sample_window=0.06)
        Traceback (most recent call last):
        ...
        ValueError: sample_window=0.06 is invalid: need a whole multiple of time_step=0.025
    """

    process_intensity: Float[ArrayLike, ""] = eqx.field(
        default=LIBRARY["process_noise"], converter=float_leaf
    )
    measurement_intensity: Float[ArrayLike, ""] = eqx.field(
        default=LIBRARY["measurement_noise"], converter=float_leaf
    )
    process_shape: Callable[[Array], Array] = eqx.field(static=True, default=uniform_field)
    time_step: float | None = eqx.field(static=True, default=None)
    sample_window: float = eqx.field(static=True, default=LIBRARY["sample_window"])
    method: str = eqx.field(static=True, default=LIBRARY["noise_method"])
    filter_time_step: float | None = eqx.field(static=True, default=None)

    def __post_init__(self):
        if self.filter_time_step is None:
            given = self.time_step is not None
            self.filter_time_step = self.time_step if given else FILTER_NOISE_STEP
        if self.time_step is None and self.method in NOISE_STEPS:
            self.time_step = NOISE_STEPS[self.method]

    def __check_init__(self):
        if self.method not in NOISE_METHODS:
            raise ValueError(f"method={self.method!r} is invalid: choose one of {NOISE_METHODS}")
        check_scalar("process_intensity", self.process_intensity, nonnegative=True)
        check_scalar("measurement_intensity", self.measurement_intensity, nonnegative=True)
        if not callable(self.process_shape):
            raise ValueError(
                f"process_shape={self.process_shape!r} is invalid: need a function b1(xi)"
            )
        for name in ("time_step", "sample_window", "filter_time_step"):
            v = getattr(self, name)
            if not isinstance(v, int | float | np.floating) or not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r} is invalid: need a finite value > 0")
        if not _is_multiple(self.sample_window, self.time_step):
            raise ValueError(
                f"sample_window={self.sample_window!r} is invalid: need a whole multiple of "
                f"time_step={self.time_step!r}"
            )


def check_noise_method(scenario) -> None:
    """Refuse `noise.method="exponential"` beyond `FIXED_STEP_LIMIT` unknowns, when the
    step is built (`simulate`): the averaged outputs' filters, which have their own step,
    and a scenario built before its observer is swapped in are not refused for it."""
    if scenario.noise.method == "exponential" and scenario.mesh.n_unknowns > FIXED_STEP_LIMIT:
        raise ValueError(
            f"noise.method='exponential' is invalid with n_elements="
            f"{scenario.mesh.n_elements}: its step holds dense n x n matrices, allowed up "
            f"to {FIXED_STEP_LIMIT} unknowns; above that use method='shark'"
        )


def _interval_count(scenario) -> int:
    # Case 1 intervals, or 0 for policies that do not switch (or cannot say: traced period).
    if not isinstance(scenario.policy, AbstractSwitchedGuidance):
        return 0
    try:
        return scenario.policy.intervals(scenario.t_final)
    except ValueError:
        return 0


def _intervals_text(scenario) -> str:
    count = _interval_count(scenario)
    return f", {count} switching intervals" if count else ""


def _is_multiple(value: float, step: float) -> bool:
    ratio = value / step
    return round(ratio) >= 1 and abs(ratio - round(ratio)) < 1e-9 * max(1.0, ratio)


class SolverSettings(eqx.Module):
    """Time integration of the noise-free system (docs/reproduction.md §6).

    `"etdrk4"` (the default) is Krogstad's exponential Runge-Kutta method
    (`jaxsense.ExponentialRK`): the stiff linear part enters through the
    `phi` functions of `h M^-1 A`, the sensor terms are integrated to fourth order, with
    equal steps of at most `dt` that land on every save time and every knot of a planned
    path. At the default `dt = 0.025` the error norms of the paper run lie within 1e-6
    (relative; measured 6e-9) of Dopri8 at `rtol = 1e-12`, and every policy of the paper
    study within 1e-6 of a run at `dt / 10` (`benchmarks/work_precision.py` measures it,
    `tests/test_integrators.py` and `tests/test_simulate.py` check it). `dt = 0.05` is
    twice as fast and still 1.6e-7 on the paper run, but 1.3e-6 for Case 1 with period 0.1
    and 3.4e-6 for the reversed two-sensor Case 2.

    `"eigen"` is the same method in the eigenvectors of `M^-1 A`
    (`jaxsense.DiagonalExponentialRK`): exact in the whole linear part there, element by
    element, with two `n x n` products per stage where the nodal step reads eleven `phi`
    matrices; the same numbers up to rounding amplified by the eigenvectors' condition
    number (8.5e5 at the paper's values; the paper run's error norms to T = 2 agree to
    5e-13), at about the same cost (`benchmarks/README.md`, "Engines"). It refuses, naming
    `"etdrk4"`, a process whose eigenvalues are complex or whose eigenvectors are too
    ill-conditioned (`cond > 1e10`: stronger transport against diffusion, e.g. half the
    paper's `a1`). `"lawson4"` and `"lawson3"` are integrating-factor (Lawson) methods with
    the RK4 and Kutta tableaus: less accurate at a given step, but the only ones that also
    integrate the covariance (`expected_error`).

    The adaptive diffrax solvers (`"tsit5"`, `"dopri5"`, `"dopri8"`, `"kvaerno5"`) use PID
    step-size control at `rtol`, `atol` on the full state/estimate system; `dt` is then
    unused. With noise the SDE step is `Noise.method`'s at `noise.time_step`:
    `StochasticExponentialRK2` (the default) or GeneralShARK (written out, `_shark.py`).

    `banded` chooses how the constant operators are applied by the adaptive solvers:
    `None` (automatic: banded above `DENSE_LIMIT` unknowns, the measured crossover),
    `True` or `False`.

    The fields, which are also the constructor's arguments (in this order):

    Attributes:
        solver: one of `"etdrk4"` (default, `LIBRARY["solver"]`), `"eigen"`,
            `"lawson4"`, `"lawson3"`, `"tsit5"`, `"dopri5"`, `"dopri8"`, `"kvaerno5"`.
        rtol: the adaptive solvers' relative tolerance, in `[1e-14, 1)` (default
            `LIBRARY["rtol"]` = 1e-10).
        atol: their absolute tolerance, in `(0, 1)` (default `LIBRARY["atol"]` = 1e-12).
        max_steps: the adaptive solvers' step limit, an integer `>= 1` (default
            `LIBRARY["max_steps"]` = 200 000).
        dt: the fixed-step methods' largest step, in time units, `> 0` (default
            `LIBRARY["dt"]` = 0.025).
        banded: `None`, `True` or `False` (above).

    Returns:
        (SolverSettings): a pytree of static fields (changing one recompiles).

    Raises:
        ValueError: if `solver` is not one of the names above; `rtol` or `atol` is not in
            `(0, 1)`; `rtol < 1e-14` (float64 cannot resolve it); `max_steps` is not an
            integer `>= 1`; `dt` is not a finite value `> 0`; `banded` is not `None`,
            `True` or `False`. `Scenario` also refuses a fixed-step solver above 2048
            unknowns (its dense `phi` matrices).

    Examples:
        >>> import jaxsense as js
        >>> js.SolverSettings().solver, js.SolverSettings(dt=0.05).steps(0.5)
        ('etdrk4', 10)
        >>> adaptive = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, solver=js.SolverSettings("tsit5", rtol=1e-8))
        >>> js.simulate(adaptive).error_norms.shape
        (3,)
        >>> js.SolverSettings("rk45")
        Traceback (most recent call last):
        ...
        ValueError: solver='rk45' is invalid: choose one of ('etdrk4', ...)
    """

    solver: str = eqx.field(static=True, default=LIBRARY["solver"])
    rtol: float = eqx.field(static=True, default=LIBRARY["rtol"])
    atol: float = eqx.field(static=True, default=LIBRARY["atol"])
    max_steps: int = eqx.field(static=True, default=LIBRARY["max_steps"])
    dt: float = eqx.field(static=True, default=LIBRARY["dt"])
    banded: bool | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.solver not in SOLVERS:
            raise ValueError(f"solver={self.solver!r} is invalid: choose one of {SOLVERS}")
        for name in ("rtol", "atol"):
            v = getattr(self, name)
            if not isinstance(v, int | float | np.floating) or not (np.isfinite(v) and 0 < v < 1):
                raise ValueError(f"{name}={v!r} is invalid: need a value in (0, 1)")
        if self.rtol < RTOL_FLOOR:
            raise ValueError(
                f"rtol={self.rtol!r} is invalid: need rtol >= {RTOL_FLOOR:g}; float64 resolves "
                "relative changes of 2.2e-16 only, so no solver can meet a tighter tolerance"
            )
        if not isinstance(self.max_steps, int | np.integer) or self.max_steps < 1:
            raise ValueError(f"max_steps={self.max_steps!r} is invalid: need an integer >= 1")
        if not isinstance(self.dt, int | float | np.floating) or not (
            np.isfinite(self.dt) and self.dt > 0
        ):
            raise ValueError(f"dt={self.dt!r} is invalid: need a finite step > 0")
        if self.banded not in (None, True, False):
            raise ValueError(f"banded={self.banded!r} is invalid: need None, True or False")

    @property
    def fixed_step(self) -> bool:
        """True for the fixed-step integrating-factor methods."""
        return self.solver in _FIXED_STEP

    def make_solver(self) -> diffrax.AbstractSolver:
        """The diffrax solver named by `solver`."""
        if self.fixed_step:
            cls, method = _FIXED_STEP[self.solver]
            return getattr(integrators, cls)(method)
        return _SOLVER_CLASSES[self.solver]()

    def controller(self, policy: AbstractGuidance | None = None):
        """diffrax's PID controller; it steps onto the knots of an open-loop path, where
        the velocity has kinks (else the gradients would be accurate to ~1e-3 only)."""
        pid = diffrax.PIDController(rtol=self.rtol, atol=self.atol)
        if not isinstance(policy, AbstractContinuousGuidance):
            return pid
        knots = policy.knot_times()
        if knots is None:
            return pid
        return diffrax.ClipStepSizeController(pid, step_ts=knots)

    def steps(self, duration: float, multiple: int = 1) -> int:
        """Number of equal fixed steps over `duration`: a multiple of `multiple`, each at
        most `dt` (the save times and knots then fall on steps)."""
        blocks = max(1, math.ceil(duration / (multiple * self.dt) - 1e-9))
        return blocks * multiple

    def tightened(self, factor: float = 10.0) -> SolverSettings:
        """The same settings with both tolerances and the fixed step divided by `factor`."""
        return SolverSettings(
            self.solver,
            self.rtol / factor,
            self.atol / factor,
            self.max_steps,
            self.dt / factor,
            self.banded,
        )


class Scenario(eqx.Module):
    """Everything one simulation needs, on the line or in the plane: the sensors, the
    process, the space (`mesh`), the guidance law, the horizon, the solver, the noise, the
    observer and how the sensors move.

    The sensors decide the space: `Scenario(Sensors([0.5]))` is the paper's line (a `Mesh`,
    `Process`, kinematic sensors, `SolverSettings`), `Scenario(plane.Sensors([(0.5, 0.5)]))`
    the plane (a `plane.Grid`, `plane.PlaneProcess`, `plane.Vehicles`,
    `plane.SolverSettings`). A part left out (`None`) is that space's default, read from
    `jaxsense._defaults.LIBRARY` on the line. `simulate`, `expected_error` and
    `run_ensemble` take either.

    `t_final` and `num_saves` are static (they fix the number of Case 1 intervals and the
    shape of the output); the saves are `num_saves` uniform times from 0 to `t_final`.

    Arguments:
        sensors: a `Sensors` (the line) or a `jaxsense.plane.Sensors` (the plane); it
            decides the space and every default below.
        process (Process | plane.PlaneProcess | None): the PDE: a `Process` on the line
            (default `Process()`, the paper's coefficients), a `plane.PlaneProcess` in
            the plane.
        mesh: the space: a `Mesh` (default `Mesh(LIBRARY["elements"])`, 80 elements on
            `[0, 1]`) or a `plane.Grid` (default `PLANE["grid"]` elements per side).
        policy (AbstractGuidance | None): the guidance law (default `FixedGuidance()`):
            `SwitchingGuidance` (Case 1), `LyapunovGuidance` (Case 2), `OpenLoopGuidance`,
            `RecedingHorizonGuidance`, or the plane's laws of the same names.
        t_final: the horizon `T`, in the model's (nondimensional) time units, `> 0`
            (default `LIBRARY["t_final"]` / `PLANE["t_final"]`, 10).
        num_saves: the number of save times, an integer `>= 2` (default
            `LIBRARY["saves"]` = 201 on the line, `PLANE["saves"]` = 101 in the plane).
        solver (SolverSettings | plane.SolverSettings | None): a `SolverSettings` (the
            line) or a `plane.SolverSettings` (default: that class with its defaults).
        noise (Noise | plane.PlaneNoise | None): `None` (noise-free, the default), a
            `Noise` on the line or a `plane.PlaneNoise` in the plane.
        observer: `DistributedOutputs()` (the paper's, the default), `AveragedOutputs`
            (both spaces) or, in the plane, the older `plane.PlaneFilter`.
        motion: how the sensors move: `Kinematic()` on the line (default), a
            `plane.Vehicles` in the plane (default `Vehicles()`).

    Returns:
        (Scenario): an immutable pytree: its arrays are leaves (differentiable,
            vmappable), the parts that fix shapes are static. `dimension` is 1 or 2,
            `space` is `mesh`.

    Raises:
        ValueError: if `sensors` is not a `Sensors`; if a part is of the wrong kind for
            the space (e.g. a `plane.Grid` with line sensors); if `t_final` is not a finite
            value `> 0` or `num_saves` not an integer `>= 2`; if a sensor's support leaves
            the domain; with noise, if `t_final` (or Case 1's `switch_period`) is not a
            whole multiple of `noise.time_step`; if an `AveragedOutputs` prior has the
            wrong shape or is combined with Case 1. Every message names the parameter.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> line = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> line.dimension, line.mesh.n_unknowns, line.save_times().tolist()
        (1, 7, [0.0, 0.25, 0.5])
        >>> flat = js.Scenario(plane.Sensors([(0.5, 0.5)]), mesh=plane.Grid(8, 8))
        >>> flat.dimension, type(flat.motion).__name__
        (2, 'Vehicles')
        >>> js.Scenario(js.Sensors([0.5]), num_saves=1)
        Traceback (most recent call last):
        ...
        ValueError: num_saves=1 is invalid: need an integer >= 2
    """

    sensors: AbstractSensors
    process: eqx.Module
    mesh: AbstractSpace
    policy: eqx.Module
    t_final: float = eqx.field(static=True)
    num_saves: int = eqx.field(static=True)
    solver: eqx.Module
    noise: eqx.Module | None
    observer: AbstractObserver
    motion: AbstractMotion

    def __init__(
        self,
        sensors: AbstractSensors,
        process=None,
        mesh: AbstractSpace | None = None,
        policy=None,
        t_final: float | None = None,
        num_saves: int | None = None,
        solver=None,
        noise=None,
        observer: AbstractObserver | None = None,
        motion: AbstractMotion | None = None,
    ):
        require_float64("Scenario")
        if not isinstance(sensors, AbstractSensors):
            raise ValueError(
                f"sensors={sensors!r} is invalid: need a Sensors (e.g. Sensors([0.5]); in "
                "the plane a jaxsense.plane.Sensors)"
            )
        given = dict(
            process=process,
            mesh=mesh,
            policy=policy,
            t_final=t_final,
            num_saves=num_saves,
            solver=solver,
            noise=noise,
            observer=DistributedOutputs() if observer is None else observer,
            motion=motion,
        )
        self.sensors = sensors
        for name, value in sensors.complete(given).items():
            setattr(self, name, value)

    def __check_init__(self):
        if not isinstance(self.observer, AbstractObserver):
            raise ValueError(
                f"observer={self.observer!r} is invalid: need DistributedOutputs() or "
                "AveragedOutputs(gain, prior, initial_state)"
            )
        if not isinstance(self.motion, AbstractMotion):
            raise ValueError(f"motion={self.motion!r} is invalid: need an AbstractMotion")
        if not isinstance(self.t_final, int | float | np.floating | np.integer) or not (
            np.isfinite(self.t_final) and self.t_final > 0
        ):
            raise ValueError(f"t_final={self.t_final!r} is invalid: need a finite value > 0")
        if not isinstance(self.num_saves, int | np.integer) or self.num_saves < 2:
            raise ValueError(f"num_saves={self.num_saves!r} is invalid: need an integer >= 2")
        self.sensors.check_scenario(self)

    @property
    def dimension(self) -> int:
        """1 on the line, 2 in the plane."""
        return self.mesh.dimension

    def require_line(self, what: str, instead: str) -> None:
        """`ValueError` naming `what` (a tool of the line only) for a plane scenario."""
        if self.dimension != 1:
            raise ValueError(f"{what} is invalid for a plane scenario: {instead}")

    @property
    def space(self) -> AbstractSpace:
        """The scenario's space: `mesh` (a `Mesh` on the line, a `plane.Grid` in the plane)."""
        return self.mesh

    # The older `PlaneScenario`'s attribute names, read from a plane scenario: each warns,
    # naming where the value lives now (docs/architecture.md, "One vocabulary").
    def _older(self, name: str, new: str):
        if self.dimension != 2:
            raise AttributeError(f"'Scenario' object has no attribute {name!r}")
        warnings.warn(
            f"Scenario.{name} (PlaneScenario's name) is deprecated: use scenario.{new}",
            DeprecationWarning,
            stacklevel=3,
        )
        value = self
        for part in new.split("."):
            value = getattr(value, part)
        return value

    grid = property(lambda self: self._older("grid", "mesh"))
    positions = property(lambda self: self._older("positions", "sensors.positions"))
    shape = property(lambda self: self._older("shape", "sensors.shape"))
    vehicles = property(lambda self: self._older("vehicles", "motion"))
    filter = property(lambda self: self._older("filter", "observer"))
    dt = property(lambda self: self._older("dt", "solver.dt"))
    control_period = property(lambda self: self._older("control_period", "solver.control_period"))
    steps_per_control = property(
        lambda self: self._older("steps_per_control", "solver.steps_per_control")
    )

    def check_memory(self) -> None:
        """Raise `ValueError` (naming the sizes and the estimate) when one run would not fit
        in this machine's memory. Called by the entry points that run the scenario
        (`simulate`, `expected_error`, the filters, the planners, the designs, the
        ensembles, the studies' checks) before any compute; building a scenario allocates
        nothing, so a constructor need not refuse it."""
        self.sensors.check_memory(self)

    def memory_estimate(self) -> int:
        """Bytes held by the largest arrays of one run (a lower bound of its peak).

        Counted: the saved states (true, estimate, nominal, error), Case 1's saves of
        every interval (the scan keeps `intervals x num_saves` of them before picking),
        the Brownian path of a noisy run and the constant operators (dense `n x n` up to
        `observer.DENSE_LIMIT` unknowns or with a fixed-step solver, banded otherwise).
        """
        # (the last axis: also right for a batch, whose leaves carry a leading axis)
        n, m = self.mesh.n_unknowns, self.sensors.positions.shape[-1]
        row = 4 * n + 2 * m + 1
        saves = self.num_saves * row * max(1, _interval_count(self))
        noise = 0 if self.noise is None else (self.steps + 1) * (1 + m)
        if self.noise is not None and self.noise.method == "exponential":
            noise += (self.steps + 1) * n  # the auxiliary channels of the exact process noise
        dense = self.solver.fixed_step or n <= DENSE_LIMIT
        operators = 16 * n * n if dense else 16 * n
        return 8 * (saves + noise + operators)

    def trajectory_bytes(self) -> int:
        """Bytes of the `Trajectory` one run returns (states, estimates, nominal, positions)."""
        # (the last axis: also right for a batch, whose leaves carry a leading axis)
        n, m = self.mesh.n_unknowns, self.sensors.positions.shape[-1]
        return 8 * self.num_saves * (3 * n + m + 1)

    @property
    def noise_time_step(self) -> float:
        """The fixed step of a noisy run: `noise.time_step`, or `noise.filter_time_step`
        where the observer is an `AveragedOutputs` filter."""
        if isinstance(self.observer, AveragedOutputs) and isinstance(self.noise, Noise):
            return self.noise.filter_time_step
        return self.noise.time_step

    @property
    def steps(self) -> int:
        """Number of fixed steps of a noisy run."""
        return round(self.t_final / self.noise_time_step)

    def save_times(self) -> Float[Array, " num_saves"]:
        return jnp.linspace(0.0, self.t_final, self.num_saves)

    def with_elements(self, n_elements: int | None) -> Scenario:
        """The same scenario on a mesh of `n_elements` (`None`: unchanged), e.g. a reduced
        model for design or onboard prediction."""
        if n_elements is None or n_elements == self.mesh.n_elements:
            return self
        if isinstance(self.observer, AveragedOutputs) and self.observer.prior is not None:
            raise ValueError(
                f"n_elements={n_elements} is invalid for a scenario whose observer has a "
                f"prior: Sigma_0 is given on its mesh of {self.mesh.n_elements} elements; "
                "build the observer's prior on the new mesh and set it with eqx.tree_at"
            )
        mesh = Mesh(n_elements, self.mesh.length, self.mesh.quadrature_order, self.mesh.sensor_rule)
        return eqx.tree_at(lambda s: s.mesh, self, mesh)


def check_line_scenario(scenario: Scenario) -> None:
    """The line's checks of a scenario's parts (`Sensors.check_scenario`)."""
    for name, kind, example in (
        ("process", Process, "Process()"),
        ("mesh", Mesh, "Mesh(80)"),
        ("solver", SolverSettings, "SolverSettings()"),
        ("motion", Kinematic, "Kinematic()"),
    ):
        value = getattr(scenario, name)
        if not isinstance(value, kind):
            raise ValueError(
                f"{name}={value!r} is invalid: need a {kind.__name__} (e.g. {example})"
            )
    if not isinstance(scenario.policy, AbstractGuidance):
        raise ValueError(f"policy={scenario.policy!r} is invalid: need an AbstractGuidance")
    if isinstance(scenario.observer, AveragedOutputs):
        _check_averaged(scenario, scenario.observer)
    elif not isinstance(scenario.observer, DistributedOutputs):
        raise ValueError(
            f"observer={type(scenario.observer).__name__} is invalid on the line: need "
            "DistributedOutputs() or AveragedOutputs(gain, prior, initial_state)"
        )
    if scenario.solver.fixed_step and scenario.mesh.n_unknowns > FIXED_STEP_LIMIT:
        raise ValueError(
            f"solver={scenario.solver.solver!r} is invalid with n_elements="
            f"{scenario.mesh.n_elements}: the exponential methods hold dense n x n phi "
            f"matrices, allowed up to {FIXED_STEP_LIMIT} unknowns; above that choose "
            "SolverSettings('tsit5') or 'kvaerno5' (banded operators, O(n) a step)"
        )
    _check_process(scenario)
    length = scenario.mesh.length
    hw = _concrete(scenario.sensors.shape.half_width)
    if hw is not None:  # the rule the CLI also applies before importing JAX
        check_sensor_centres(_concrete(scenario.sensors.positions), hw, length)

    if scenario.noise is not None:
        if not isinstance(scenario.noise, Noise):
            raise ValueError(f"noise={scenario.noise!r} is invalid: need a Noise or None")
        step = scenario.noise_time_step
        if not _is_multiple(scenario.t_final, step):
            name = "time_step" if step == scenario.noise.time_step else "filter_time_step"
            raise ValueError(
                f"t_final={scenario.t_final!r} is invalid with noise: need a whole multiple "
                f"of noise.{name}={step!r}"
            )
        switched = isinstance(scenario.policy, AbstractSwitchedGuidance)
        period = scenario.policy.switch_period if switched else None
        period = None if period is None else _concrete(period)
        period = None if period is None else float(period)
        if period is not None and not _is_multiple(period, step):
            raise ValueError(
                f"switch_period={period!r} is invalid with noise: need a whole multiple "
                f"of noise.time_step={step!r}"
            )
        if period is not None and scenario.noise.sample_window > period + 1e-12:
            raise ValueError(
                f"noise.sample_window={scenario.noise.sample_window!r} is invalid: it may "
                f"not exceed switch_period={period!r}"
            )


def _check_process(scenario: Scenario) -> None:
    """The process's fields against the scenario: a `PiecewiseLinear` spans the mesh's
    domain; a function of position is sampled at the mesh's Gauss points (where the
    assembly reads it): finite, of the points' shape, and `a1 > 0`; the source likewise at
    `t = 0`; the source's paths that exist."""
    process, mesh = scenario.process, scenario.mesh
    points, _ = mesh.quadrature()
    fields = [*((name, label) for name, label in _COEFFICIENTS)]
    fields += [("initial_condition", None), ("initial_estimate", None), ("source", None)]
    for name, label in fields:
        value = getattr(process, name)
        shown = name if label is None else f"{name} ({label})"
        if isinstance(value, PiecewiseLinear) and not math.isclose(
            value.length, mesh.length, rel_tol=1e-12
        ):
            raise ValueError(
                f"{shown}=PiecewiseLinear(..., length={value.length!r}) is invalid: its knots "
                f"must span the mesh's domain, length={mesh.length!r}"
            )
        if label is None or not callable(value) or isinstance(value, PiecewiseLinear):
            continue
        _check_sampled(shown, value(points), points, positive=name == "diffusion")
    if process.source is not None:
        try:
            sampled = process.source(points, jnp.zeros((), points.dtype))
        except Exception as error:  # noqa: BLE001  (any failure: the message names it)
            raise ValueError(
                f"source={process.source!r} is invalid: calling it as f(xi, t) with an array "
                f"of positions and t = 0 failed ({type(error).__name__}: {error})"
            ) from error
        _check_sampled("source", sampled, points)


def _check_sampled(name: str, sampled, points, *, positive: bool = False) -> None:
    if not is_concrete(sampled):
        return
    values = np.asarray(sampled)
    try:
        values = np.broadcast_to(values, points.shape)
    except ValueError:
        raise ValueError(
            f"{name} is invalid: at an array of positions of shape {points.shape} it returned "
            f"shape {values.shape}; need a function returning one value per position"
        ) from None
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} is invalid: it is not finite at some of the mesh's points")
    if positive and not np.all(values > 0):
        where = float(np.asarray(points)[np.unravel_index(np.argmin(values), points.shape)])
        raise ValueError(
            f"{name} is invalid: need a value > 0 everywhere, and it is {values.min()!r} at "
            f"xi = {where!r}"
        )


def check_line_memory(scenario: Scenario) -> None:
    """The line's memory guard (`Sensors.check_memory`)."""
    check_memory(
        f"this scenario (n_elements={scenario.mesh.n_elements}, num_saves="
        f"{scenario.num_saves}{_intervals_text(scenario)})",
        scenario.memory_estimate(),
        "reduce n_elements, num_saves or the number of switching intervals",
    )


def _check_averaged(scenario: Scenario, observer: AveragedOutputs) -> None:
    n = scenario.mesh.n_unknowns
    prior = observer.prior
    if prior is not None and is_concrete(prior) and np.shape(prior) != (n, n):
        raise ValueError(
            f"observer.prior has shape {np.shape(prior)}: need ({n}, {n}), one row and "
            "column per Galerkin unknown of the scenario's mesh"
        )
    if isinstance(scenario.policy, AbstractSwitchedGuidance):
        raise ValueError(
            f"policy={type(scenario.policy).__name__} (Case 1) is invalid with averaged "
            "outputs: its jumps go to the largest distributed output error over the "
            "support, which the averaged outputs y_k = ∫ c_k x + v_k do not measure"
        )
