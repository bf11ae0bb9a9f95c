"""`jaxsense plane simulate | animate`: the options (as data, no JAX) and what each writes.

The model options default to the Python API's defaults (`PlaneScenario()` and its parts),
stated once here for the parser; `tests/test_plane_cli.py` checks that they agree.
"""

from __future__ import annotations

import argparse
import json
import time
from argparse import Namespace
from pathlib import Path

from .._options import FORCE, Option, finite_float, flag, int_at_least, nonnegative_float
from .._options import positive_float as positive

POLICIES = ("fixed", "case1", "case2", "case2-reversed")
ANIMATION_FILES = (
    "plane_animation.gif",
    "plane_snapshots.png",
    "plane_error.png",
    "plane_run.json",
)


def point(text: str) -> tuple[float, float]:
    """`"x,y"` as a pair of finite floats."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a point x,y") from None
    if not all(abs(v) < float("inf") for v in (x, y)):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite point x,y")
    return (x, y)


MODEL = [
    Option("--policy", {
        "choices": POLICIES, "default": "case1",
        "help": "guidance: vehicles at rest, Case 1 (steer to the largest |c e| of the support, "
        "re-chosen every --switch-period), Case 2 (3.16) as printed, or with the sign reversed"}),
    Option("--positions", {
        "type": point, "nargs": "+", "default": [(0.45, 0.4), (0.45, 0.6)], "metavar": "X,Y",
        "help": "initial vehicle positions (one X,Y per vehicle)"}),
    Option("--grid", {
        "type": int_at_least(2), "nargs": "+", "default": [64], "metavar": "N",
        "help": "elements per side: N (square) or NX NY"}),
    Option("--length", {"type": positive, "nargs": 2, "default": [1.0, 1.0],
                        "metavar": ("LX", "LY"), "help": "side lengths of the rectangle"}),
    Option("--wind", {"type": finite_float, "nargs": 2, "default": [0.15, 0.05],
                      "metavar": ("VX", "VY"), "help": "constant wind a2"}),
    Option("--swirl", {"type": finite_float, "default": None, "metavar": "S",
                       "help": "a cellular swirl of this strength instead of --wind"}),
    Option("--diffusion", {"type": positive, "default": 5e-3, "help": "a1"}),
    Option("--decay", {"type": nonnegative_float, "default": 3e-3, "help": "a3"}),
    Option("--blob", {"type": point, "default": (0.3, 0.4), "metavar": "X,Y",
                      "help": "centre of the initial blob"}),
    Option("--blob-width", {"type": positive, "default": 0.1, "help": "width of the blob"}),
    Option("--radius", {"type": positive, "default": 0.1, "help": "sensor support radius r"}),
    Option("--max-speed", {"type": nonnegative_float, "default": 0.2, "help": "vehicle |v| limit"}),
    Option("--max-acceleration", {"type": positive, "default": 1.0,
                                  "help": "vehicle |a| limit"}),
    Option("--response-time", {"type": positive, "default": 0.2,
                               "help": "autopilot time constant of velocity tracking"}),
    Option("--min-separation", {"type": nonnegative_float, "default": 0.1,
                                "help": "least distance between vehicle centres"}),
    Option("--gamma", {"type": nonnegative_float, "default": 10.0, "help": "Case 2 gain"}),
    Option("--switch-period", {"type": positive, "default": 0.5,
                               "help": "Case 1: period of choosing a new target"}),
    Option("--t-final", {"type": positive, "default": 10.0, "help": "final time T"}),
    Option("--dt", {"type": positive, "default": None,
                    "help": "time step (default: min(0.05, half the advective CFL step))"}),
    Option("--saves", {"type": int_at_least(2), "default": 101, "help": "saved times"}),
    Option("--outputs", {
        "choices": ("distributed", "averaged"), "default": "distributed",
        "help": "distributed: the paper's output c x on each support, gain C*; averaged: one "
        "output ∫ c_k x + v_k per vehicle, gain --gain"}),
    Option("--gain", {
        "choices": ("adjoint", "kalman"), "default": "adjoint",
        "help": "with --outputs averaged: C* or the reduced-rank Kalman-Bucy gain"}),
    Option("--modes", {"type": int_at_least(1), "nargs": 2, "default": [12, 12],
                       "metavar": ("KX", "KY"), "help": "Kalman gain: the lowest modes kept"}),
    Option("--process-noise", {"type": nonnegative_float, "default": 1e-3,
                               "help": "Kalman gain: process noise intensity q"}),
    Option("--measurement-noise", {"type": positive, "default": 1e-3,
                                   "help": "Kalman gain: measurement noise intensity r"}),
    Option("--prior-variance", {"type": nonnegative_float, "default": 1e-2,
                                "help": "Kalman gain: prior variance p0 of the initial error"}),
]  # fmt: skip

SUBCOMMANDS = {
    "simulate": (
        "run one planar simulation and write JSON",
        "Run one simulation in the plane and write JSON with config, t, error_l2, "
        "sensor_positions ([K][m][2]), velocities, expected_error_l2 (Kalman gain: "
        "sqrt(tr(M P)) of its reduced covariance) and solver statistics (to stdout without "
        "--output).",
        [*MODEL,
         Option("--output", {"type": Path, "default": None, "help": "JSON file (default: stdout)"}),
         flag("--force", "overwrite an existing --output")],
    ),
    "animate": (
        "animate one planar run: field, estimate, error and vehicle tracks",
        "Run one simulation in the plane and write plane_animation.gif (and .mp4 with "
        "--mp4, through ffmpeg), plane_snapshots.png (field, estimate and error at five "
        "times), plane_error.png (||e(t)||) and plane_run.json.",
        [*MODEL,
         Option("--out", {"type": Path, "default": Path("plane"),
                          "help": "output directory (created if missing)"}),
         Option("--fps", {"type": int_at_least(1), "default": 10, "help": "frames per second"}),
         flag("--mp4", "also write plane_animation.mp4 (needs ffmpeg)"),
         FORCE],
    ),
}  # fmt: skip


def files(args: Namespace) -> list[str]:
    if args.plane_command == "simulate":
        return [] if args.output is None else [args.output.name]
    return list(ANIMATION_FILES) + (["plane_animation.mp4"] if args.mp4 else [])


def scenario(args: Namespace):
    """The `PlaneScenario` of the options (validated by its constructors)."""
    from . import (
        Blob,
        ConstantWind,
        ErrorGradient,
        FixedVehicles,
        Grid,
        LargestError,
        PlaneFilter,
        PlaneProcess,
        PlaneScenario,
        RadialSmoothedBox,
        Swirl,
        Vehicles,
    )  # fmt: skip

    if len(args.grid) > 2:
        raise ValueError(f"--grid={args.grid} is invalid: give N or NX NY")
    nx, ny = (args.grid * 2)[:2]
    lx, ly = args.length
    wind = ConstantWind(*args.wind) if args.swirl is None else Swirl(args.swirl)
    policy = {
        "fixed": FixedVehicles(),
        "case1": LargestError(period=args.switch_period),
        "case2": ErrorGradient(args.gamma),
        "case2-reversed": ErrorGradient(args.gamma, reverse=True),
    }[args.policy]
    if args.outputs == "distributed" and args.gain != "adjoint":
        raise ValueError(
            f"--gain={args.gain} is invalid with --outputs distributed: use "
            "--outputs averaged (the paper's distributed output has no Kalman gain)"
        )
    filter_ = None
    if args.outputs == "averaged":
        filter_ = PlaneFilter(
            args.gain,
            tuple(args.modes),
            args.process_noise,
            args.measurement_noise,
            args.prior_variance,
        )
    return PlaneScenario(
        filter=filter_,
        grid=Grid(nx, ny, lx, ly),
        process=PlaneProcess(args.diffusion, args.decay, wind, Blob(args.blob, args.blob_width)),
        positions=tuple(args.positions),
        shape=RadialSmoothedBox(args.radius),
        vehicles=Vehicles(
            args.max_speed, args.max_acceleration, args.response_time, args.min_separation
        ),
        policy=policy,
        t_final=args.t_final,
        dt=args.dt,
        num_saves=args.saves,
    )


def _config(args: Namespace) -> dict:
    skip = {"command", "plane_command", "output", "out", "force", "fps", "mp4"}
    config = {k: v for k, v in vars(args).items() if k not in skip}
    config["positions"] = [list(p) for p in args.positions]
    config["blob"] = list(args.blob)
    return config


def _run(args: Namespace, save_fields: bool):
    from . import simulate

    scenario_ = scenario(args)
    start = time.perf_counter()
    run = simulate(scenario_, save_fields=save_fields)
    run.error_norms.block_until_ready()
    wall = time.perf_counter() - start
    if int(run.result) != 0:
        raise RuntimeError(
            f"the planar solve failed (result code {int(run.result)}: "
            f"{'the state became non-finite' if int(run.result) == -1 else 'diffrax error'}); "
            f"try a smaller --dt than {scenario_.dt:g}"
        )
    payload = {
        "config": _config(args),
        "t": run.times.tolist(),
        "error_l2": run.error_norms.tolist(),
        "sensor_positions": run.sensor_positions.tolist(),
        "velocities": run.velocities.tolist(),
        **(
            {}
            if run.expected_error_norms is None
            else {"expected_error_l2": run.expected_error_norms.tolist()}
        ),
        "solver": {
            "name": "plane ETDRK4 (modal diffusion exact, fixed step)",
            "dt": scenario_.dt,
            "num_steps": int(run.num_steps),
            "grid": [scenario_.grid.nx, scenario_.grid.ny],
            "contacts": int(run.contacts),
            "result": int(run.result),
            "succeeded": True,
            "wall_time_s": wall,
        },
    }
    return scenario_, run, payload


def simulate(args: Namespace, out) -> str:
    _, _, payload = _run(args, save_fields=False)
    if out is None:
        return json.dumps(payload, indent=1)
    out.json(args.output.name, payload)
    return ""


def animate(args: Namespace, out) -> str:
    import shutil

    import numpy as np

    if args.mp4 and shutil.which("ffmpeg") is None:  # refused before the run
        raise ValueError("--mp4 needs ffmpeg on the PATH (the GIF needs only pillow)")

    from .. import plot
    from .._io import save_animation

    scenario_, run, payload = _run(args, save_fields=True)
    times, tracks = np.asarray(run.times), np.asarray(run.sensor_positions)
    extent = (scenario_.grid.lx, scenario_.grid.ly)
    radius = float(scenario_.shape.radius)
    states, errors = np.asarray(run.states), np.asarray(run.errors)
    indices = np.linspace(0, len(times) - 1, 5).round().astype(int).tolist()
    snapshots = plot.figure_plane_snapshots(times, states, errors, tracks, extent, radius, indices)
    figure, ax = plot.plt.subplots(figsize=(6, 4))
    curves = {args.policy: run.error_norms}
    if run.expected_error_norms is not None:
        curves["expected by the Kalman model, sqrt(tr(M P))"] = run.expected_error_norms
    plot.plot_curves(times, curves, ax, log=True)
    ax.set_ylabel("‖e(t)‖ (L2)")
    figure.tight_layout()
    out.figures({"plane_snapshots.png": snapshots, "plane_error.png": figure})
    for suffix in (".gif", ".mp4") if args.mp4 else (".gif",):
        animation = plot.animate_plane(times, states, errors, tracks, extent, radius, fps=args.fps)
        save_animation(out.directory / f"plane_animation{suffix}", animation, args.fps)
    out.json("plane_run.json", payload)
    return f"wrote {', '.join(files(args))} to {out.directory}"
