"""The plane's parts of the one `jaxsense.Scenario`: its sensors, its solver settings, its
defaults and its checks; and `PlaneScenario`, the older constructor, now an alias.

`Scenario(plane.Sensors(positions, shape), process, mesh, policy, t_final, num_saves,
solver, noise, observer, motion)` in the plane takes a `Grid` as its space (`mesh`), a
`PlaneProcess`, one of the plane's guidance laws, a `plane.SolverSettings(dt,
control_period, modes)`, a `PlaneNoise` or `None`, the paper's `DistributedOutputs()`,
an `AveragedOutputs(gain, prior, initial_state)` or a `PlaneFilter` as observer, and
`Vehicles` as motion. Time is in two levels: the vehicles'
autopilot runs every `control_period` (commands held in between: a sampled-data loop, as on
a real vehicle); the solver takes `dt`, a whole fraction of it, so that refining `dt`
converges at the integrator's order to one and the same closed loop. `dt` (an upper bound;
default `1.25 h / max|a2|`, an advective CFL number of at most 1.25, inside the explicit
part's RK4 stability region: |λ dt| <= 2.8 on the imaginary axis against the largest
advective eigenvalue `≈ √3 |a2| / h` of `M⁻¹Adv`, i.e. CFL <= 1.6; the accuracy it buys is
measured in `benchmarks/plane.py`'s work-precision section) is shrunk to divide the control
period, and the control period to divide `t_final` when the scenario is built. Saves fall
on steps (exact) when the save interval is a multiple of `dt`, as at the defaults;
otherwise they are interpolated linearly.
"""

from __future__ import annotations

import math
import warnings

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_memory, is_concrete, require_float64
from .._defaults import PLANE
from .._guidance import RecedingHorizonGuidance
from .._observers import AveragedOutputs, DistributedOutputs
from .._problem import Scenario
from .._space import AbstractSensors, fill_defaults
from ._coefficients import check_process
from ._filtering import PlaneFilter, filter_model
from ._grid import Grid, wind_speed_bound
from ._guidance import AbstractPlanePolicy, FixedGuidance, SwitchingGuidance, from_line_law
from ._noise import PlaneNoise
from ._process import PlaneProcess
from ._sensors import RadialSmoothedBox, check_positions
from ._vehicles import Vehicles, check_separation

# The default step's advective CFL bound: RK4 is stable to about 1.6.
MAX_CFL = 1.25
T_FINAL, NUM_SAVES, CONTROL_PERIOD = PLANE["t_final"], PLANE["saves"], PLANE["control_period"]


def _as_tuple(modes):
    return tuple(modes) if isinstance(modes, list) else modes


class SolverSettings(eqx.Module):
    """The plane's time stepping: fixed steps of at most `dt` (`None`: the advective CFL
    bound above) inside control periods of `control_period` (see the module's docstring).
    `Scenario` resolves them: its `solver.dt` divides `solver.control_period`, which
    divides `t_final`. The fields, which are also the constructor's arguments (in this
    order; static):

    `modes` is the resolution of the plane's reduced covariances: the `Kx x Ky` lowest
    modes on which an `AveragedOutputs(Gain("kalman"))` integrates its Riccati equation
    and `jaxsense.expected_error` its Lyapunov equation (for every observer). It lives
    here, beside `dt`, because it says how accurately a covariance is computed, not what
    is observed; a `PlaneFilter` keeps its own `modes`, as before.

    Attributes:
        dt: the largest step, in time units, `> 0`, or `None` (default: the advective CFL
            bound `1.25 h / max|a2|`).
        control_period: the autopilot's sampling period, in time units, `> 0` (default
            `PLANE["control_period"]` = 0.05).
        modes: `(Kx, Ky)`, the modes the reduced covariances keep, two integers `>= 1`
            (default `PLANE["modes"]` = (12, 12); at most the grid's `(nx - 1, ny - 1)`
            are used).

    Returns:
        (SolverSettings): the settings; the scenario holds them resolved.

    Raises:
        ValueError: if `dt` is not `None` or a finite value `> 0`, `control_period`
            not a finite value `> 0`, or `modes` not two integers `>= 1`; `Scenario`
            also refuses `dt` or `control_period` above `t_final`.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                        num_saves=3, solver=plane.SolverSettings(dt=0.03))
        >>> scenario.solver.control_period, scenario.solver.dt
        (0.05, 0.025)
        >>> plane.SolverSettings(dt=-1.0)
        Traceback (most recent call last):
        ...
        ValueError: dt=-1.0 is invalid: need None or 0 < dt <= t_final
    """

    dt: float | None = eqx.field(static=True, default=None)
    control_period: float = eqx.field(static=True, default=CONTROL_PERIOD)
    modes: tuple[int, int] = eqx.field(static=True, default=PLANE["modes"], converter=_as_tuple)

    def __check_init__(self):
        dt, period = self.dt, self.control_period
        if dt is not None and not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r} is invalid: need None or 0 < dt <= t_final")
        if not (isinstance(period, int | float) and math.isfinite(period) and period > 0):
            raise ValueError(f"control_period={period!r} is invalid: need 0 < value <= t_final")
        if (
            not isinstance(self.modes, tuple)
            or len(self.modes) != 2
            or not all(isinstance(k, int | np.integer) and k >= 1 for k in self.modes)
        ):
            raise ValueError(f"modes={self.modes!r} is invalid: need two integers >= 1")

    def resolved(self, grid: Grid, process: PlaneProcess, t_final: float) -> SolverSettings:
        """These settings with `dt` dividing the control period and the period `t_final`."""
        if self.dt is not None and self.dt > t_final:
            raise ValueError(f"dt={self.dt!r} is invalid: need None or 0 < dt <= t_final")
        if self.control_period > t_final:
            raise ValueError(
                f"control_period={self.control_period!r} is invalid: need 0 < value <= t_final"
            )
        periods = max(1, math.ceil(t_final / self.control_period - 1e-9))
        control = float(t_final) / periods
        dt = self.dt
        if dt is None:
            speed = wind_speed_bound(process.wind, grid)
            dt = MAX_CFL * min(grid.spacing) / max(speed, 1e-12)
        per_period = max(1, math.ceil(control / dt - 1e-9))
        return SolverSettings(control / per_period, control, self.modes)

    def step_count(self, t_final: float) -> int:
        """The number of steps to `t_final` (resolved settings: `dt` divides it)."""
        return round(t_final / self.dt)

    @property
    def steps_per_control(self) -> int:
        return round(self.control_period / self.dt)


class Sensors(AbstractSensors):
    """Sensors in the plane: `positions` `(m, 2)`, each sensing with a `RadialSmoothedBox`
    (`shape`) around it. Building a `Scenario` from them makes a plane scenario.

    `jaxsense.Scenario(plane.Sensors(...))` is how a plane scenario is built (the older
    `PlaneScenario(...)` is deprecated); its parts left out are the plane's defaults
    (`jaxsense._defaults.PLANE`).

    Arguments:
        positions (ArrayLike): the centres, shape `(m, 2)`, in units of length (default
            one sensor at the centre of the unit square). `Scenario` checks that every
            support disc lies inside the rectangle and that the vehicles are at least
            `Vehicles.min_separation` apart.
        shape: the support, a `RadialSmoothedBox` (default: radius
            `PLANE["half_width"]` = 0.1).

    Returns:
        (Sensors): a pytree; `positions` `(m, 2)`, `count` is `m`.

    Raises:
        ValueError: if float64 is off, `shape` is not a `RadialSmoothedBox`, or
            `positions` does not have shape `(m, 2)` with `m >= 1`.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> sensors = plane.Sensors([(0.3, 0.4), (0.6, 0.6)])
        >>> sensors.count, sensors.positions.shape
        (2, (2, 2))
        >>> scenario = js.Scenario(sensors, mesh=plane.Grid(8, 8), t_final=0.5, num_saves=3)
        >>> js.simulate(scenario).sensor_positions.shape
        (3, 2, 2)
        >>> plane.Sensors([(0.5,)])
        Traceback (most recent call last):
        ...
        ValueError: positions has shape (1, 1): need (m, 2) with m >= 1 sensors
    """

    positions: Float[Array, "m 2"]
    shape: RadialSmoothedBox

    def __init__(self, positions=((0.5, 0.5),), shape: RadialSmoothedBox | None = None):
        require_float64("plane.Sensors")
        self.shape = RadialSmoothedBox() if shape is None else shape
        if not isinstance(self.shape, RadialSmoothedBox):
            raise ValueError(f"shape={self.shape!r} is invalid: need a RadialSmoothedBox")
        if isinstance(positions, jax.core.Tracer):  # validated where it was concrete
            self.positions = positions
            return
        p = np.asarray(positions, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
            raise ValueError(f"positions has shape {p.shape}: need (m, 2) with m >= 1 sensors")
        self.positions = p

    @property
    def count(self) -> int:
        return self.positions.shape[0]

    def complete(self, parts: dict) -> dict:
        """The plane's defaults for the parts left out, and the step resolved."""
        defaults = dict(
            process=PlaneProcess,
            mesh=lambda: Grid(PLANE["grid"], PLANE["grid"]),
            policy=FixedGuidance,
            t_final=lambda: T_FINAL,
            num_saves=lambda: NUM_SAVES,
            solver=SolverSettings,
            motion=Vehicles,
        )
        parts = fill_defaults(parts, defaults)
        parts["policy"] = from_line_law(parts["policy"])  # the line's laws are the plane's
        t_final = parts["t_final"]
        if not (isinstance(t_final, int | float) and math.isfinite(t_final) and t_final > 0):
            raise ValueError(f"t_final={t_final!r} is invalid: need a finite time > 0")
        for name, kind, example in (
            ("mesh", Grid, "plane.Grid(64, 64)"),
            ("process", PlaneProcess, "plane.PlaneProcess()"),
            ("solver", SolverSettings, "plane.SolverSettings()"),
        ):
            if not isinstance(parts[name], kind):
                raise ValueError(
                    f"{name}={parts[name]!r} is invalid in the plane: need a {kind.__name__} "
                    f"(e.g. {example})"
                )
        parts["t_final"] = float(t_final)
        parts["solver"] = parts["solver"].resolved(parts["mesh"], parts["process"], t_final)
        return parts

    def check_scenario(self, scenario: Scenario) -> None:
        if not isinstance(scenario.motion, Vehicles):
            raise ValueError(
                f"motion={scenario.motion!r} is invalid in the plane: need a plane.Vehicles"
            )
        if isinstance(scenario.policy, RecedingHorizonGuidance):
            check_receding(scenario.policy, scenario.motion)
        elif not isinstance(scenario.policy, AbstractPlanePolicy):
            raise ValueError(
                f"policy={scenario.policy!r} is invalid in the plane: need one of the plane's "
                "laws (plane.FixedGuidance, SwitchingGuidance, LyapunovGuidance, "
                "OpenLoopGuidance, or the line's FixedGuidance, SwitchingGuidance, "
                "LyapunovGuidance) or a RecedingHorizonGuidance"
            )
        observer = scenario.observer
        if not isinstance(observer, DistributedOutputs | AveragedOutputs | PlaneFilter):
            raise ValueError(
                f"observer={type(observer).__name__} is invalid in the plane: need "
                "DistributedOutputs(), AveragedOutputs(gain, prior, initial_state) or a "
                "plane.PlaneFilter"
            )
        averaged = isinstance(observer, AveragedOutputs | PlaneFilter)
        if averaged and isinstance(scenario.policy, SwitchingGuidance):
            raise ValueError(
                "policy=SwitchingGuidance (Case 1) is invalid with a filter: it steers to the "
                "largest distributed output error, which averaged outputs do not measure"
            )
        if scenario.noise is not None and not isinstance(scenario.noise, PlaneNoise):
            raise ValueError(f"noise={scenario.noise!r} is invalid: need None or a PlaneNoise")
        if isinstance(observer, AveragedOutputs):
            check_averaged(observer, scenario.noise)
        model = filter_model(scenario)
        check_process(scenario.process, scenario.mesh, honest=model is not None and model.honest)
        if not isinstance(self.positions, jax.core.Tracer):
            p = check_positions(scenario.mesh, self.shape.half_width, self.positions)
            check_separation(p, scenario.motion)

    def check_memory(self, scenario: Scenario) -> None:
        # Fields of the grid's size per stage, the saved fields and, for the Kalman gain,
        # a few covariances of the kept modes dominate memory.
        grid, kept = scenario.mesh, 0
        model = filter_model(scenario)
        if model is not None and model.gain == "kalman":
            kept = math.prod(model.block(grid))
        check_memory(
            f"a {grid.nx} x {grid.ny} planar run",
            8 * (grid.n_unknowns * (2 * scenario.num_saves + 40) + 12 * kept**2),
            "use a coarser grid, fewer saves or fewer Kalman modes",
        )


def check_averaged(observer: AveragedOutputs, noise: PlaneNoise | None) -> None:
    """`AveragedOutputs` in the plane: a scalar prior variance `p0` on the modes, and a
    Kalman gain whose model (`q, r, ℓ`) the scenario's `PlaneNoise` gives, with `r > 0`.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> check_averaged(js.AveragedOutputs(js.KALMAN, 1e-2), plane.PlaneNoise())
        >>> check_averaged(js.AveragedOutputs(js.KALMAN), None)
        Traceback (most recent call last):
        ...
        ValueError: noise=None is invalid with Gain('kalman') in the plane: ...
    """
    prior = observer.prior
    if prior is not None:
        if np.shape(prior) != ():
            raise ValueError(
                f"observer.prior has shape {np.shape(prior)} in the plane: need a scalar "
                "variance p0 >= 0 of the modes (the prior p0 g_ij, as "
                "PlaneFilter.prior_variance)"
            )
        if is_concrete(prior) and not (np.isfinite(prior) and float(prior) >= 0):
            raise ValueError(
                f"observer.prior={float(prior)!r} is invalid in the plane: need a finite "
                "variance p0 >= 0"
            )
    if observer.gain.kind != "kalman":
        return
    if noise is None:
        raise ValueError(
            "noise=None is invalid with Gain('kalman') in the plane: the Kalman gain's "
            "model reads q, r and the length scale from the scenario's plane.PlaneNoise"
        )
    r = noise.measurement_intensity
    if is_concrete(r) and not float(r) > 0:
        raise ValueError(
            f"noise.measurement_intensity={float(r)!r} is invalid with Gain('kalman'): the "
            "gain divides by r, need r > 0"
        )


def check_receding(policy: RecedingHorizonGuidance, vehicles: Vehicles) -> None:
    """The line's receding-horizon law in the plane: planned by `plane.receding_horizon` on
    the scenario's own grid, within the vehicles' speed limit."""
    if policy.model_elements is not None:
        raise ValueError(
            f"model_elements={policy.model_elements!r} is invalid in the plane: the plan is "
            "computed on the scenario's own grid (None)"
        )
    speed = vehicles.max_speed
    if is_concrete(speed) and not np.isclose(policy.max_speed, float(speed), rtol=0, atol=1e-12):
        raise ValueError(
            f"max_speed={policy.max_speed!r} is invalid in the plane: the vehicles' limit "
            f"motion.max_speed={float(speed):g} bounds the plan; give the law the same value"
        )


def PlaneScenario(
    grid: Grid | None = None,
    process: PlaneProcess | None = None,
    positions=((0.5, 0.5),),
    shape: RadialSmoothedBox | None = None,
    vehicles: Vehicles | None = None,
    policy: AbstractPlanePolicy | None = None,
    t_final: float = T_FINAL,
    dt: float | None = None,
    num_saves: int = NUM_SAVES,
    control_period: float = CONTROL_PERIOD,
    filter: PlaneFilter | None = None,
    noise: PlaneNoise | None = None,
) -> Scenario:
    """Deprecated: the plane's scenario is `jaxsense.Scenario(plane.Sensors(positions,
    shape), process, grid, policy, t_final, num_saves, plane.SolverSettings(dt,
    control_period), noise, observer=filter, motion=vehicles)`, which this returns."""
    require_float64("PlaneScenario")
    warnings.warn(
        "jaxsense.plane.PlaneScenario is deprecated: use jaxsense.Scenario(plane.Sensors("
        "positions, shape), process, grid, policy, t_final, num_saves, plane.SolverSettings("
        "dt, control_period), noise, observer=filter, motion=vehicles)",
        DeprecationWarning,
        stacklevel=2,
    )
    if filter is not None and not isinstance(filter, PlaneFilter):
        raise TypeError(f"filter={filter!r} is invalid: need None or a PlaneFilter")
    return Scenario(
        Sensors(positions, shape),
        process,
        grid,
        policy,
        t_final,
        num_saves,
        SolverSettings(dt, control_period),
        noise,
        filter,
        vehicles,
    )
