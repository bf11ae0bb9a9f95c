"""The library's names and defaults, in plain Python (no JAX).

`LIBRARY` holds the numerical defaults that the pytrees (`Mesh`, `SolverSettings`) read;
`PRESETS` names the sets of choices a study may take instead of them (the paper's study
integrates with Tsit5 and the paper's two-point Gauss rule); `StudyConfig` is the
configuration of the studies and of the command line, whose options are generated from its
fields. Kept free of heavy imports so that `jaxsense --help` and argument errors answer at
once.
"""

from __future__ import annotations

import dataclasses

# Every solver name `SolverSettings` accepts (checked against its classes in `_problem`).
SOLVERS = ("etdrk4", "eigen", "lawson4", "lawson3", "tsit5", "dopri5", "dopri8", "kvaerno5")
SENSOR_RULES = ("exact", "gauss")  # checked against `_fem`'s rules
NOISE_METHODS = ("shark", "exponential")  # `Noise.method`: the SDE step of a noisy line run
# Each method's default fixed step (`Noise.time_step` and `--noise-step` when not given):
# GeneralShARK is explicit and needs 0.005 at n = 80 (eigenvalues down to about -400); the
# exponential step is exact in the stiff part and runs at the noise-free `dt`.
NOISE_STEPS = {"shark": 0.005, "exponential": 0.025}
# The averaged outputs' filters have a step of their own (`ExponentialEulerMaruyama`, weak
# order one: it damps each step's noise by exp(h L), a relative bias of about -lambda h in a
# mode of rate lambda), kept at its value before the line's default step changed; a
# `Noise.time_step` that is given is theirs too.
FILTER_NOISE_STEP = 0.005

# The library's defaults, read by the pytrees (`Process`, `Mesh`, `Sensors`, `Noise`,
# `SolverSettings`, `Scenario`, `LyapunovGuidance`) and by `StudyConfig`. The paper's
# values where it states them; the reasons for the others are in the pytrees' docstrings,
# docs/reproduction.md and benchmarks/README.md ("Why this default").
LIBRARY = {
    "diffusion": 5e-3,  # a1
    "advection": 0.15,  # a2
    "decay": 3e-3,  # a3
    "length": 1.0,  # l
    "half_width": 0.1,  # dxi = l/10
    "flat_fraction": 0.6,  # c = 1 on |xi - s| <= 0.6 dxi
    "sigma_min": 0.1,  # d at the sensor centre (not stated)
    "sigma_max": 1.0,  # d outside the support (not stated)
    "elements": 80,
    "t_final": 10.0,
    "saves": 201,
    "gamma": 1.0,
    "process_noise": 1e-3,
    "measurement_noise": 1e-3,
    "noise_method": "exponential",  # the SDE step (docs/reproduction.md, "Noise")
    "noise_step": NOISE_STEPS["exponential"],  # the default method's (NOISE_STEPS)
    "sample_window": 0.05,
    # the designs (`design.optimal_placement`, `design.optimal_path`; not in the paper)
    # placements: projected L-BFGS until the relative projected gradient is below the
    # tolerance (`_descent.stationarity`), at most 100 iterations (it converged in 5-13 on
    # m = 1-4, benchmarks/results/design_convergence.json); Adam's 40 steps were the old
    # default. The learning rate is L-BFGS's first step (Adam's initial rate).
    "placement_method": "lbfgs",
    "placement_iterations": 100,
    "placement_tolerance": 1e-4,
    "placement_learning_rate": 0.01,  # in units of length
    "path_knots": 21,  # one velocity knot every T/20 = 0.5 s
    "path_iterations": 60,
    "path_learning_rate": 0.1,  # on u, v = v_max tanh(u)
    "path_tolerance": 1e-4,  # Adam stops early only if it meets the stopping rule
    "solver": "etdrk4",
    "rtol": 1e-10,
    "atol": 1e-12,
    "dt": 0.025,
    "max_steps": 200_000,
    "quadrature": 2,
    "sensor_rule": "exact",
}
# The plane's defaults (`jaxsense.plane`), read by its pytrees and designs and by the
# `jaxsense plane` options: one table for both, as `LIBRARY` is for the line. The model is
# the line's (a1, a3, the support half-width, the horizon) made planar, with a wind
# (a2x, a2y) and a Gaussian blob as initial field; the vehicles' limits and the Kalman
# gain's model are this library's choices (docs/plane.md).
PLANE = {
    "grid": 64,  # elements per side
    "length": 1.0,  # each side of the rectangle
    "gauss_points": 3,  # per element and axis, for the sensor terms
    "coefficient_quadrature": 4,  # per element and axis, for varying a1, a3 and the source
    "diffusion": 5e-3,  # a1
    "decay": 3e-3,  # a3
    "wind": (0.15, 0.05),  # a constant a2
    "swirl": 0.05,  # a cellular swirl's strength
    "blob_center": (0.3, 0.4),
    "blob_width": 0.1,
    "blob_amplitude": 1.0,
    "half_width": 0.1,  # the support disc's radius
    "flat_fraction": 0.6,
    "sigma_min": 0.1,
    "sigma_max": 1.0,
    "max_speed": 0.2,
    "max_acceleration": 1.0,
    "response_time": 0.2,  # the autopilot's velocity-tracking time constant
    "min_separation": 0.1,
    "gamma": 10.0,  # Case 2 (a scale for vehicles that saturate; 1 on the line)
    "switch_period": 0.5,  # Case 1
    "settle_time": 1.0,  # Case 1: time to reach a target
    "t_final": 10.0,
    "saves": 101,
    "control_period": 0.05,  # the autopilot's sampling period
    "process_noise": 1e-3,  # q (PlaneNoise, and the Kalman gain's model)
    "measurement_noise": 1e-3,  # r
    "prior_variance": 1e-2,  # p0 of the Kalman gain's prior
    "length_scale": 0.1,  # of the process noise's spectrum
    "modes": (12, 12),  # kept by the reduced-rank Kalman gain
    "placement_iterations": 25,
    "placement_learning_rate": 0.01,  # in units of length
    "path_knots": 11,
    "path_iterations": 30,
    "path_learning_rate": 0.2,
    "update_period": 1.0,  # receding horizon
    "horizon": 2.0,
    "rhc_iterations": 5,
    "rhc_learning_rate": 0.2,
}
# The `jaxsense plane` commands' own study choices, where they differ from the library's:
# two vehicles under Case 1 and shorter designs (docs/plane_study.md was computed with them).
PLANE_COMMANDS = {
    "policy": "case1",
    "positions": ((0.45, 0.4), (0.45, 0.6)),
    "design_iterations": 20,
}
# Learning the process from recorded data (`identify`, and the `jaxsense estimate` and
# `identify` commands): what is learnt, the descent's limits, the filter's initial estimate.
IDENTIFY = {
    "parameters": ("advection",),
    "max_iterations": 200,  # L-BFGS iterations at most (Newton steps follow)
    "tolerance": 1e-9,  # on the Newton decrement g^T H^-1 g
    "knots": 0,  # `--diffusion-knots` etc.: a coefficient's profile knots; 0: a constant
    "initial_estimate": "zero",  # the filter's start mean: zero, paper or a FILE.npy
}
INITIAL_ESTIMATES = ("zero", "paper")  # named initial estimates (else a .npy of values)
# Named sets of choices that differ from `LIBRARY`: `--preset NAME` on the command line,
# `StudyConfig.preset(NAME)` in Python. "paper": the section-4 study's integrator and
# quadrature (MATLAB's ode23s there; Tsit5 at rtol 1e-10 here, and the composite two-point
# Gauss rule for the sensor integrals too), which `reproduce` and `compare` use.
PRESETS = {
    "library": {name: LIBRARY[name] for name in ("solver", "sensor_rule")},
    "paper": {"solver": "tsit5", "sensor_rule": "gauss"},
}
# The preset each subcommand uses unless `--preset` is given: the studies keep the paper's
# choices (their documented numbers), single runs, ensembles and sweeps the library's.
COMMAND_PRESETS = {
    "reproduce": "paper",
    "compare": "paper",
    "simulate": "library",
    "montecarlo": "library",
    "sweep": "library",
}

POLICIES = ("fixed", "case1", "case2", "case2-reversed")  # the paper's study
# Every policy a scenario can be given by name. "case1-window": Case 1 with no jump longer
# than max_speed * switch_period (SwitchingGuidance(max_speed=...); not in the paper; at
# the defaults, 0.2 * 0.5 = dxi, it is the paper's Case 1: give a shorter --switch-period).
GUIDANCE_POLICIES = (*POLICIES, "case1-window", "rhc")
POLICY_LABELS = {
    "fixed": "fixed",
    "case1": "Case 1 (3.5)",
    "case1-window": "Case 1, jumps <= v_max dt (not in paper)",
    "case2": "Case 2 (3.16), as printed",
    "case2-reversed": "Case 2, reversed sign (not in paper)",
    "rhc": "receding-horizon gradient guidance (not in paper)",
}
SENSOR_LAYOUTS = {"one sensor": (0.5,), "two sensors": (0.475, 0.525)}


def _param(default, help: str, *, kind: str, minimum: int | None = None, choices=None):
    """A `StudyConfig` field that is also a command-line option (`--name-with-dashes`):
    `kind` is what the option accepts ("positive", "nonnegative", "finite" floats,
    "integer" >= `minimum`, or one of `choices`); the CLI is generated from these."""
    metadata = {"help": help, "kind": kind, "minimum": minimum, "choices": choices}
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Every parameter of the section-4 study. Paper values unless marked otherwise.

    This is the one source of the studies' and the command line's defaults: the options of
    `jaxsense` are generated from the fields declared with `_param` (name, type, default,
    allowed range, help). `StudyConfig()` is the paper study (`PRESETS["paper"]`: Tsit5 and
    the two-point Gauss rule); `StudyConfig.preset("library")` takes the library's
    integrator and sensor rule instead, as `jaxsense simulate`, `montecarlo` and `sweep` do.
    """

    diffusion: float = _param(LIBRARY["diffusion"], "a1 (paper)", kind="positive")
    advection: float = _param(LIBRARY["advection"], "a2 (paper)", kind="finite")
    decay: float = _param(LIBRARY["decay"], "a3 (paper)", kind="finite")
    length: float = LIBRARY["length"]  # l, paper
    half_width: float = _param(
        LIBRARY["half_width"], "sensor half-support dxi = l/10 (paper)", kind="positive"
    )
    flat_fraction: float = LIBRARY["flat_fraction"]  # c = 1 on |xi - s| <= 0.6 dxi, paper
    sigma_min: float = LIBRARY["sigma_min"]  # not stated (unused without noise)
    sigma_max: float = LIBRARY["sigma_max"]  # not stated (unused without noise)
    elements: int = _param(
        LIBRARY["elements"], "number n of P1 elements, n - 1 unknowns (paper)", kind="integer",
        minimum=2,
    )  # fmt: skip
    quadrature: int = _param(
        LIBRARY["quadrature"], "Gauss-Legendre points per element for every integral (paper)",
        kind="integer", minimum=2,
    )  # fmt: skip
    sensor_rule: str = _param(
        PRESETS["paper"]["sensor_rule"], "quadrature of the sensor integrals: exact "
        "(piecewise-exact on the supports) or gauss (the paper's composite rule with "
        "--quadrature points per element)", kind="choice", choices=SENSOR_RULES,
    )  # fmt: skip
    t_final: float = _param(
        LIBRARY["t_final"], "final time T (not stated: 1.5 transport times l/a2)", kind="positive"
    )
    saves: int = _param(
        LIBRARY["saves"], "number K of uniform save times from 0 to T inclusive",
        kind="integer", minimum=2,
    )  # fmt: skip
    gamma: float = _param(
        LIBRARY["gamma"], "Case 2 gain gamma >= 0 of (3.16) (not stated)", kind="finite"
    )
    switch_period: float = _param(
        0.5, "Case 1 switching period dt of (3.5) (not stated: dxi/period = 0.2 > a2)",
        kind="positive",
    )  # fmt: skip
    search_points: int = _param(
        201, "Case 1 argmax grid: odd number of candidates over the support (spacing dxi/100)",
        kind="integer", minimum=3,
    )  # fmt: skip
    solver: str = _param(
        PRESETS["paper"]["solver"], "time integrator (SolverSettings.solver)", kind="choice",
        choices=SOLVERS,
    )  # fmt: skip
    rtol: float = _param(
        LIBRARY["rtol"], "relative tolerance of the adaptive solvers", kind="positive"
    )
    atol: float = _param(
        LIBRARY["atol"], "absolute tolerance of the adaptive solvers", kind="positive"
    )
    dt: float = _param(
        LIBRARY["dt"], "largest step of the fixed-step solvers (etdrk4, eigen, lawson*)",
        kind="positive",
    )  # fmt: skip
    profile_times: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)  # Figure 4.3 snapshots
    # The noisy study (not in the paper's section 4; see docs/reproduction.md, "Noise").
    process_noise: float = _param(
        LIBRARY["process_noise"],
        "intensity q of the process noise b1 w(t), b1 = 1",
        kind="nonnegative",
    )
    measurement_noise: float = _param(
        LIBRARY["measurement_noise"],
        "intensity r of each sensor's noise v_k(t)",
        kind="nonnegative",
    )
    # None: the method's step (NOISE_STEPS), filled in by __post_init__
    noise_step: float | None = _param(
        None, "fixed step of the SDE solver (default: the --noise-method's, "
        + ", ".join(f"{name} {step}" for name, step in NOISE_STEPS.items()) + ")",
        kind="positive",
    )  # fmt: skip
    # The averaged outputs' filters' step (`Noise.filter_time_step`); None: `noise_step`
    # where it is not the method's own step, else FILTER_NOISE_STEP (`filter_step()`).
    # Not filled in here: `dataclasses.replace(config, noise_step=...)` must reach it.
    filter_noise_step: float | None = None
    noise_method: str = _param(
        LIBRARY["noise_method"], "the SDE step: exponential (exact in the stiff part, the "
        "process noise sampled exactly; stable at the noise-free step) or shark "
        "(GeneralShARK, strong order 1.5 at --noise-step)", kind="choice",
        choices=NOISE_METHODS,
    )  # fmt: skip
    sample_window: float = _param(
        LIBRARY["sample_window"],
        "Case 1: window over which a sensor averages its noisy output",
        kind="positive",
    )
    runs: int = _param(256, "Monte Carlo runs per policy (and layout)", kind="integer", minimum=2)
    seed: int = _param(0, "integer seed of the noise", kind="integer")
    # Gradient-based guidance (not in the paper; see docs/gradient_guidance.md).
    max_speed: float = _param(
        0.2, "speed limit v_max of the rhc policy (and of every moving policy in compare)",
        kind="positive",
    )  # fmt: skip
    rhc_update_period: float = 0.5  # receding horizon: plan every 0.5 s ...
    rhc_horizon_updates: int = 4  # ... over a 2 s horizon ...
    rhc_iterations: int = 10  # ... with 10 Adam steps ...
    rhc_learning_rate: float = 0.1  # ... on u, v = v_max tanh(u)
    model_elements: int = _param(
        40, "elements of the reduced model that rhc predicts with and compare designs on",
        kind="integer", minimum=2,
    )  # fmt: skip

    def __post_init__(self):
        if self.noise_step is None and self.noise_method in NOISE_STEPS:
            object.__setattr__(self, "noise_step", NOISE_STEPS[self.noise_method])

    def filter_step(self) -> float:
        """The averaged outputs' filters' noisy step: `filter_noise_step` if set, else
        `noise_step` where it is not the method's own (`NOISE_STEPS`: given), else
        `FILTER_NOISE_STEP`."""
        if self.filter_noise_step is not None:
            return self.filter_noise_step
        if self.noise_step != NOISE_STEPS.get(self.noise_method):
            return self.noise_step
        return FILTER_NOISE_STEP

    @classmethod
    def preset(cls, name: str, **changes) -> StudyConfig:
        """The study's configuration with the choices of `PRESETS[name]` (then `changes`)."""
        if name not in PRESETS:
            raise ValueError(f"preset={name!r} is invalid: choose one of {tuple(PRESETS)}")
        return cls(**{**PRESETS[name], **changes})

    def as_dict(self) -> dict:
        """JSON-ready copy (tuples become lists)."""
        return {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()
        }


@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """The comparison's optimiser settings (`jaxsense compare`; not in the paper): fewer
    iterations than the library's designs take by default (`LIBRARY`: 60 path steps), and
    for the placement the old projected Adam run for all its 25 steps (`placement_tolerance`
    0: no early stop) rather than the library's L-BFGS, every step run (tolerances 0), which
    its documented numbers (docs/comparison*) were computed with. Its JSON records whether
    each placement converged."""

    placement_iterations: int = 25
    placement_learning_rate: float = LIBRARY["placement_learning_rate"]
    placement_method: str = "adam"
    placement_tolerance: float = 0.0
    path_knots: int = LIBRARY["path_knots"]
    path_iterations: int = 40
    path_learning_rate: float = LIBRARY["path_learning_rate"]
    path_tolerance: float = 0.0  # every step, as documented (no early stop)
