"""Work-precision diagram of the paper run: seconds per simulation against accuracy.

In the style of the SciML benchmark diagrams: every solver setting is one point, every
solver (or way of running it) one curve, on log-log axes.

The problem ("the paper run") is the two-sensor Case 2 scenario as printed,
`Scenario(sensors=Sensors([0.475, 0.525]), policy=LyapunovGuidance(1.0), t_final=10.0)`
with the defaults (n = 80 elements, 201 saves), in float64.

- Accuracy x: `max over t = 1, 2, ..., 10 of |‖e(t)‖ / ‖e_ref(t)‖ - 1|` (save indices
  20, 40, ..., 200), the reference being jaxsense Dopri8 at rtol 1e-12 / atol 1e-14 with the
  same sensor rule ("exact" for the jaxsense curves, "gauss", the paper's composite
  two-point rule, for tsit5[gauss] and for SciPy, whose model uses that rule).
- Work y: wall seconds of one simulation. jaxsense: the median of warm runs of
  `jax.block_until_ready(js.simulate(scenario))` after a compiling first call. SciPy
  (`scipy_baseline.py`, an independent NumPy/SciPy implementation): the median of 3
  `solve_ivp` runs when one takes under 1 s, else one run. Batches: the wall time of one
  batched call over a grid of initial positions (s1 in [0.3, 0.475], s2 in [0.525, 0.7]),
  after a first call that compiles and warms up, divided by the number of members; two
  paths at the default step, `sweep.run(sweep.grid(...))` and a `jax.jit(jax.vmap(...))`
  over the positions leaf, the faster of them at the finer steps.

Curves: jaxsense ETDRK4 and Lawson RK4 (fixed steps dt = 0.05 / k), Tsit5 over rtol with the
exact and the Gauss sensor rule, ETDRK4 per member of a batch (1024 at the default step,
256 at finer steps); SciPy LSODA with the exact Jacobian, LSODA and RK45 without one, over
rtol (atol = rtol * 1e-2). The summary compares the public-API default (`js.simulate(scenario)`
with no SolverSettings) against the fastest SciPy point with accuracy <= 1e-6.

`--engines` (results/engines.json, the "Engines" table): issue 30's "one engine for both
spaces". ETDRK4-B in three bases (`engine_solver`): nodal (the library's default engine),
the diffusion modes (`ModalBasis`, advection explicit) and the eigenvectors of the whole
`M^-1 A` (exact linear part, ill-conditioned), at dt = 0.05 / k on the paper run (Case 2)
and with fixed sensors (single runs: interleaved rounds, minimum and median), each engine's
fastest point at or below each accuracy bar, per member of a `vmap` batch of 256 on the
paper run, and the reverse-mode gradient over the forward run. The eigenvectors are the
library's `SolverSettings("eigen")`; the diffusion modes are not offered (slower at equal
accuracy: benchmarks/README.md, "Engines"), this keeps that experiment.

Run: `python benchmarks/work_precision.py` (about 8 minutes on 2 cores; writes
benchmarks/results/work_precision.json and work_precision.png). `--quick`: a smoke run with
a batch of 64 and fewer points (work_precision_quick.json / .png). `--plot-only`: redraw the
PNG from the existing JSON without measuring anything.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see scipy_baseline.py

import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxsense import configure_xla  # noqa: E402

# Before JAX starts its backend, which reads XLA_FLAGS once: the flag the results assume.
configure_xla()

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

import jaxsense as js  # noqa: E402
from jaxsense import sweep  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scipy_baseline  # noqa: E402

RESULTS = Path(__file__).parent / "results"
QUICK = "--quick" in sys.argv
PLOT_ONLY = "--plot-only" in sys.argv
COST_RATIOS_ONLY = "--cost-ratios" in sys.argv  # only cost_ratios(): results/cost_ratios.json
ENGINES_ONLY = "--engines" in sys.argv  # only engines(): results/engines.json
NAME = "work_precision_quick" if QUICK else "work_precision"
STARTED = time.perf_counter()

POSITIONS = (0.475, 0.525)
GAMMA = 1.0
T_FINAL = 10.0
CHECK_INDICES = np.arange(20, 201, 20)  # t = 1, 2, ..., 10 (saves every 0.05)
BAR = 1e-6
REFERENCE = {"solver": "dopri8", "rtol": 1e-12, "atol": 1e-14}

DTS = (0.05, 0.025, 0.0125, 0.00625)
TSIT5_RTOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11)
TSIT5_GAUSS_RTOLS = (1e-8, 1e-9, 1e-10)
SCIPY_RTOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11)
SCIPY_METHODS = (("LSODA", "exact"), ("LSODA", None), ("RK45", None))
BATCH = 1024
DEFAULT_DT = js.SolverSettings().dt  # the public API's fixed step
FINE_BATCH = 256
FINE_BATCH_DTS = (0.05, 0.0125)  # around the default step (0.025)
ENGINES = ("nodal", "modal", "eigen")  # the bases of `engine_solver`; nodal: the default's
ENGINE_POLICIES = ("case2", "fixed")  # the paper study's continuous policies
ENGINE_DTS = (0.05, 0.025, 0.0125, 0.00625)
ENGINE_BATCH = 256
ENGINE_BATCH_DTS = (0.025, 0.0125)
ENGINE_ROUNDS = 5
ENGINE_BARS = (1e-6, 1e-7)
if QUICK:
    ENGINE_DTS = (0.05, 0.025)
    ENGINE_BATCH = 16
    ENGINE_BATCH_DTS = (0.025,)
    ENGINE_ROUNDS = 2
if QUICK:
    DTS = (0.05, 0.025)
    TSIT5_RTOLS = (1e-6, 1e-10)
    TSIT5_GAUSS_RTOLS = (1e-10,)
    SCIPY_RTOLS = (1e-6, 1e-10)
    BATCH = 64
    FINE_BATCH = 16
    FINE_BATCH_DTS = (0.05,)


def log(*args):
    print(f"[{time.perf_counter() - STARTED:7.1f} s]", *args, file=sys.stderr, flush=True)


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# ------------------------------------------------------------------------------ the problem


def make_scenario(
    settings: js.SolverSettings | None = None, rule: str = "exact", positions=POSITIONS
):
    """The paper run; `settings=None` and `rule="exact"` is exactly the public default."""
    kwargs = {}
    if settings is not None:
        kwargs["solver"] = settings
    if rule != "exact":
        kwargs["mesh"] = js.Mesh(80, sensor_rule=rule)
    return js.Scenario(
        sensors=js.Sensors(list(positions)),
        policy=js.LyapunovGuidance(GAMMA),
        t_final=T_FINAL,
        **kwargs,
    )


def accuracy(norms, reference) -> float:
    """max over t = 1..10 of |‖e(t)‖ / ‖e_ref(t)‖ - 1|."""
    norms = np.asarray(norms)[..., CHECK_INDICES]
    reference = np.asarray(reference)[..., CHECK_INDICES]
    return float(np.max(np.abs(norms / reference - 1.0)))


def timed_simulate(scenario) -> dict:
    """First call (trace + compile + run), then the median of warm runs."""
    start = time.perf_counter()
    trajectory = jax.block_until_ready(js.simulate(scenario))
    first = time.perf_counter() - start
    start = time.perf_counter()
    trajectory = jax.block_until_ready(js.simulate(scenario))
    one = time.perf_counter() - start
    repeats = 7 if one < 0.1 else 5 if one < 1.0 else 3
    times = [one]
    for _ in range(repeats - 1):
        start = time.perf_counter()
        trajectory = jax.block_until_ready(js.simulate(scenario))
        times.append(time.perf_counter() - start)
    return {
        "seconds": float(np.median(times)),
        "repeats_s": times,
        "first_call_s": first,
        "num_steps": int(trajectory.num_steps),
        "num_rejected_steps": int(trajectory.num_rejected_steps),
        "succeeded": bool(trajectory.succeeded),
        "load_average": load(),
        "_trajectory": trajectory,
    }


def public(entry: dict) -> dict:
    return {k: v for k, v in entry.items() if not k.startswith("_")}


# ------------------------------------------------------------------------------ sections


def references() -> dict:
    """Dopri8 at rtol 1e-12 with each sensor rule, and a self-check at rtol 1e-11."""
    out = {}
    for rule in ("exact", "gauss"):
        run = timed_simulate(make_scenario(js.SolverSettings(**REFERENCE), rule))
        out[rule] = run
        log(f"reference {rule}: {run['seconds']:.3f} s, {run['num_steps']} steps")
    looser = timed_simulate(
        make_scenario(js.SolverSettings(solver="dopri8", rtol=1e-11, atol=1e-13), "exact")
    )
    out["self_check_dopri8_rtol1e-11_vs_reference"] = accuracy(
        looser["_trajectory"].error_norms, out["exact"]["_trajectory"].error_norms
    )
    out["gauss_vs_exact_rule_at_reference"] = accuracy(
        out["gauss"]["_trajectory"].error_norms, out["exact"]["_trajectory"].error_norms
    )
    return out


def point(curve: str, setting: dict, run: dict, reference, **extra) -> dict:
    norms = run["_trajectory"].error_norms
    entry = {
        "curve": curve,
        "setting": setting,
        "seconds": run["seconds"],
        "accuracy": accuracy(norms, reference),
        **public(run),
        **extra,
    }
    log(
        f"{curve:24s} {json.dumps(setting):40s} {entry['seconds']:.4f} s  x={entry['accuracy']:.2e}"
    )
    return entry


def jaxsense_single_curves(refs: dict) -> list[dict]:
    ref_exact = refs["exact"]["_trajectory"].error_norms
    ref_gauss = refs["gauss"]["_trajectory"].error_norms
    points = []
    run = timed_simulate(make_scenario())
    points.append(
        point("jaxsense default", {"SolverSettings": "none (public default)"}, run, ref_exact)
    )
    for solver in ("etdrk4", "lawson4"):
        for dt in DTS:
            run = timed_simulate(make_scenario(js.SolverSettings(solver=solver, dt=dt)))
            points.append(point(f"jaxsense {solver}", {"dt": dt}, run, ref_exact))
    for rule, rtols, ref in (
        ("exact", TSIT5_RTOLS, ref_exact),
        ("gauss", TSIT5_GAUSS_RTOLS, ref_gauss),
    ):
        for rtol in rtols:
            settings = js.SolverSettings(solver="tsit5", rtol=rtol, atol=rtol * 1e-2)
            try:
                run = timed_simulate(make_scenario(settings, rule))
            except Exception as err:  # noqa: BLE001 (a failed setting is a result)
                points.append(
                    {
                        "curve": f"jaxsense tsit5 [{rule}]",
                        "setting": {"rtol": rtol},
                        "error": repr(err),
                    }
                )
                log(f"tsit5 [{rule}] rtol {rtol} failed: {err!r}")
                continue
            points.append(
                point(f"jaxsense tsit5 [{rule}]", {"rtol": rtol, "atol": rtol * 1e-2}, run, ref)
            )
    return points


def scipy_curves(ref_gauss) -> list[dict]:
    """SciPy solve_ivp over rtol; accuracy against jaxsense Dopri8 with the Gauss rule."""
    p = scipy_baseline.build_problem(POSITIONS, GAMMA, 80, T_FINAL, 201)
    points = []
    for method, jacobian in SCIPY_METHODS:
        curve = f"SciPy {method}" + (" (exact Jacobian)" if jacobian else " (no Jacobian)")
        for rtol in SCIPY_RTOLS:
            atol = rtol * 1e-2
            times = []
            sol = None
            for _ in range(3):
                start = time.perf_counter()
                sol = scipy_baseline.solve(p, method, jacobian, rtol, atol)
                times.append(time.perf_counter() - start)
                if times[0] >= 1.0:
                    break
            entry = {
                "curve": curve,
                "setting": {"rtol": rtol, "atol": atol},
                "seconds": float(np.median(times)),
                "repeats_s": times,
                "succeeded": bool(sol.success),
                "message": sol.message,
                "nfev": int(sol.nfev),
                "njev": int(sol.njev),
                "nlu": int(sol.nlu),
                "num_steps": None,
                "load_average": load(),
            }
            if sol.success and sol.y.shape[1] == 201:
                entry["accuracy"] = accuracy(scipy_baseline.error_norms(p, sol), ref_gauss)
            else:
                entry["accuracy"] = None
            points.append(entry)
            log(f"{curve:32s} rtol {rtol:.0e} {entry['seconds']:.4f} s  x={entry['accuracy']}")
    return points


def position_grid(size: int) -> np.ndarray:
    k = math.isqrt(size)
    assert k * k == size
    s1, s2 = np.meshgrid(np.linspace(0.3, 0.475, k), np.linspace(0.525, 0.7, k), indexing="ij")
    return np.stack([s1.ravel(), s2.ravel()], axis=1)


def check_members(grid: np.ndarray) -> dict[str, int]:
    """The paper member and the four corners of the grid (indices into the batch)."""
    corners = [(0.3, 0.525), (0.3, 0.7), (0.475, 0.525), (0.475, 0.7)]
    out = {}
    for c in corners:
        i = int(np.argmin(np.sum((grid - np.asarray(c)) ** 2, axis=1)))
        assert np.allclose(grid[i], c)
        out[f"{c[0]}, {c[1]}"] = i
    return out


def member_references(members: dict[str, int], grid: np.ndarray) -> np.ndarray:
    """Dopri8 rtol 1e-12 (exact rule) error norms of the check members, one vmapped call."""
    base = make_scenario(js.SolverSettings(**REFERENCE))
    fn = jax.jit(
        jax.vmap(
            lambda p: js.simulate(eqx.tree_at(lambda s: s.sensors.positions, base, p), throw=False)
        )
    )
    out = jax.block_until_ready(fn(jnp.asarray(grid[list(members.values())])))
    assert bool(np.all(np.asarray(out.result) == 0))
    return np.asarray(out.error_norms)


def vmap_runner(base):
    """`vmap` over the positions leaf only (everything else shared), under one `jax.jit`."""

    @jax.jit
    def run(positions):
        tr = jax.vmap(
            lambda p: js.simulate(eqx.tree_at(lambda s: s.sensors.positions, base, p), throw=False)
        )(positions)
        return tr.error_norms, tr.num_steps, tr.result

    return run


def library_runner(batch):
    """`sweep.run(batch)` as a user calls it (its eager `split_shared` is inside the time)."""
    tr = sweep.run(batch)
    return tr.error_norms, tr.num_steps, tr.result


def timed_batch(fn, arg, timed_calls: int) -> dict:
    """The first call (trace + compile + run) is the warm-up; then `timed_calls` calls."""
    start = time.perf_counter()
    jax.block_until_ready(fn(arg))
    first = time.perf_counter() - start
    times, out = [], None
    for _ in range(timed_calls):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(arg))
        times.append(time.perf_counter() - start)
    norms, steps, result = (np.asarray(x) for x in out)
    return {
        "seconds_per_call": float(np.median(times)),
        "repeats_s": times,
        "first_call_s (compile + warm-up run)": first,
        "num_steps": int(steps.max()),
        "all_succeeded": bool(np.all(result == 0)),
        "load_average": load(),
        "_norms": norms,
    }


def batch_point(path, size, dt, run, grid, members, refs_members, ref_paper) -> dict:
    norms = run["_norms"]
    paper = members[f"{POSITIONS[0]}, {POSITIONS[1]}"]
    per_member = {
        name: accuracy(norms[i], refs_members[j]) for j, (name, i) in enumerate(members.items())
    }
    entry = {
        "curve": "jaxsense etdrk4 batch (per member)",
        "path": path,
        "setting": {"dt": dt, "batch": size},
        "batch": size,
        "seconds": run["seconds_per_call"] / size,
        "accuracy": accuracy(norms[paper], ref_paper),
        "accuracy_is": "the member at the paper positions (0.475, 0.525) vs the single reference",
        "accuracy_max_over_corner_members_vs_own_reference": max(per_member.values()),
        "accuracy_corner_members": per_member,
        **public(run),
    }
    log(
        f"batch {path:8s} {size:5d} dt {dt}: {run['seconds_per_call']:.2f} s/call, "
        f"{entry['seconds']:.4f} s/member  x={entry['accuracy']:.2e}"
    )
    return entry


def batch_curves(ref_paper) -> list[dict]:
    """ETDRK4 per member: both paths at the default step, the faster one at finer steps."""
    grid = position_grid(BATCH)
    members = check_members(grid)
    start = time.perf_counter()
    refs_members = member_references(members, grid)
    log(f"member references: {time.perf_counter() - start:.1f} s")
    base = make_scenario()  # the public default (etdrk4, dt = DEFAULT_DT)
    points = []
    run = timed_batch(vmap_runner(base), jnp.asarray(grid), timed_calls=1)
    points.append(
        batch_point("vmap", BATCH, DEFAULT_DT, run, grid, members, refs_members, ref_paper)
    )
    start = time.perf_counter()
    batch, _ = sweep.grid(base, {"positions": grid.tolist()})
    build = time.perf_counter() - start
    run = timed_batch(library_runner, batch, timed_calls=1)
    entry = batch_point("library", BATCH, DEFAULT_DT, run, grid, members, refs_members, ref_paper)
    entry["sweep_grid_build_s (not timed)"] = build
    points.append(entry)
    del batch
    best = min(points, key=lambda e: e["seconds"])["path"]
    for p in points:
        p["best_path_at_default"] = p["path"] == best
    grid = position_grid(FINE_BATCH)
    members = check_members(grid)
    for dt in FINE_BATCH_DTS:
        base = make_scenario(js.SolverSettings(solver="etdrk4", dt=dt))
        if best == "vmap":
            fn, arg = vmap_runner(base), jnp.asarray(grid)
        else:
            fn, arg = library_runner, sweep.grid(base, {"positions": grid.tolist()})[0]
        run = timed_batch(fn, arg, timed_calls=1)
        points.append(
            batch_point(best, FINE_BATCH, dt, run, grid, members, refs_members, ref_paper)
        )
    return points


# ------------------------------------------------------------------------------ engines


def engine_scenario(policy: str, settings: js.SolverSettings | None = None):
    """The paper study's scenario `policy` at the paper positions, the exact sensor rule."""
    from jaxsense.studies import paper

    settings = settings or js.SolverSettings()
    config = paper.StudyConfig(
        sensor_rule="exact",
        solver=settings.solver,
        rtol=settings.rtol,
        atol=settings.atol,
        dt=settings.dt,
        t_final=T_FINAL,
        gamma=GAMMA,
    )
    return paper.make_scenario(POSITIONS, policy, config)


def skew_part(system: js.Tridiagonal) -> js.Tridiagonal:
    """`A_k = (A - A^T) / 2` by its bands (the advection of `A`)."""
    below = 0.5 * (system.lower[1:] - system.upper[:-1])
    zero = jnp.zeros_like(below[:1])
    return js.Tridiagonal(
        jnp.concatenate([zero, below]),
        jnp.zeros_like(system.diagonal),
        jnp.concatenate([-below, zero]),
    )


def engine_solver(policy: str, engine: str, dt: float):
    """`positions -> (error norms at the saves, ∫ ||e||^2 dt)` of the noise-free error
    system `M E' = A E - Q(s) E` by ETDRK4-B (Krogstad) with `T / dt` equal steps, in one of
    three bases (continuous policies only: fixed sensors and Case 2):

    - `"nodal"`: the library's engine (`ExponentialRK`, dense `phi(h F0)` matrices);
    - `"modal"`: the diffusion modes (`ModalBasis`: `A_s V = M V diag(lambda)`, `V^T M V =
      I`), `z' = lambda z + V^T (A_k E - Q(s) E)`, `E = V z`: diffusion and decay exact, the
      advection `A_k` explicit with the sensors (`DiagonalExponentialRK`);
    - `"eigen"`: the eigenvectors of the whole `F0 = M^-1 A` (real at the paper's values),
      `z' = Lambda z + V^-1 M^-1 (-Q(s) E)`: exact in the whole linear part, only the sensor
      terms explicit (mathematically the nodal method: `phi(h F0) = V phi(h Lambda) V^-1`),
      with an ill-conditioned `V` (`cond(V)` below): `SolverSettings("eigen")`.

    The last two cost two `n x n` products per stage (`V z` and the rate back), the nodal
    one eleven per step (stacked); all three use the observer's own sensor terms.
    Returns the function and a dict of facts about the basis.
    """
    scenario = engine_scenario(policy, js.SolverSettings(dt=dt))
    observer = js.Observer(scenario)
    mesh, process = scenario.mesh, scenario.process
    e0 = js.interpolate(mesh, process.initial_condition) - js.interpolate(
        mesh, process.initial_estimate
    )
    steps = round(T_FINAL / dt)
    facts = {}
    if engine == "nodal":
        linear = observer.linear_term("error").with_step(dt, "krogstad", True)
        rest, solver, z0 = observer.error_field, js.ExponentialRK(), e0
        v = None
    else:
        if engine == "modal":
            basis = js.ModalBasis(observer)
            v, eigenvalues, w = basis.vectors, basis.eigenvalues, basis.vectors.T
            skew = skew_part(observer.system)
        else:
            eigenvalues, vectors = np.linalg.eig(np.asarray(observer.generator))
            facts["max_imaginary_eigenvalue"] = float(np.max(np.abs(eigenvalues.imag)))
            vectors = vectors.real / np.linalg.norm(vectors.real, axis=0)
            facts["cond_V"] = float(np.linalg.cond(vectors))
            v, eigenvalues = jnp.asarray(vectors), jnp.asarray(eigenvalues.real)
            w = jnp.asarray(np.linalg.inv(vectors) @ np.asarray(observer.mass_inverse))
            skew = None
        linear = js.DiagonalLinearTerm({"error": eigenvalues}).with_step(dt)
        solver, z0 = js.DiagonalExponentialRK(), jnp.linalg.solve(v, e0)

        def rest(t, y, args):
            error = v @ y["error"]
            r = observer.error_field(t, {**y, "error": error}, None)
            rate = r["error"] if skew is None else r["error"] + skew.matvec(error)
            return {**r, "error": w @ rate}

    def solve(positions):
        y0 = {"error": z0, "positions": positions, "cost": jnp.zeros(())}
        sol = diffrax.diffeqsolve(
            diffrax.MultiTerm(linear, diffrax.ODETerm(rest)),
            solver,
            0.0,
            T_FINAL,
            dt,
            y0,
            saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, T_FINAL, 201)),
            stepsize_controller=diffrax.ConstantStepSize(),
            adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=steps),
            max_steps=steps,
        )
        errors = sol.ys["error"] if v is None else sol.ys["error"] @ v.T
        return js.error_norm(observer.mass, errors), sol.ys["cost"][-1]

    return solve, facts


def min_median(fn, arg, rounds: int) -> tuple[float, float]:
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        jax.block_until_ready(fn(arg))
        times.append(time.perf_counter() - start)
    return min(times), float(np.median(times))


def fastest_at(points: list[dict], bar: float) -> dict | None:
    ok = [p for p in points if p["accuracy"] <= bar]
    return min(ok, key=lambda p: p["seconds_min"]) if ok else None


def engines() -> dict:
    """The three bases of `engine_solver`: single runs over dt (interleaved rounds), each
    engine's fastest point at each accuracy bar, a `vmap` batch and the reverse-mode
    gradient over the forward run (module doc)."""
    out = {"engines": list(ENGINES), "policies": {}, "batch": {}, "gradient": {}}
    paper_positions = jnp.asarray(POSITIONS)
    for policy in ENGINE_POLICIES:
        reference = js.simulate(engine_scenario(policy, js.SolverSettings(**REFERENCE)))
        ref = np.asarray(reference.error_norms)
        runs = {}
        for engine in ENGINES:
            for dt in ENGINE_DTS:
                solve, facts = engine_solver(policy, engine, dt)
                fn = jax.jit(solve)
                start = time.perf_counter()
                norms, _ = jax.block_until_ready(fn(paper_positions))
                runs[engine, dt] = {
                    "fn": fn,
                    "first_call_s": time.perf_counter() - start,
                    "accuracy": accuracy(norms, ref),
                    "facts": facts,
                    "times": [],
                }
        for _ in range(ENGINE_ROUNDS):  # interleaved: every setting once per round
            for run in runs.values():
                start = time.perf_counter()
                jax.block_until_ready(run["fn"](paper_positions))
                run["times"].append(time.perf_counter() - start)
        points = []
        for (engine, dt), run in runs.items():
            points.append(
                {
                    "engine": engine,
                    "dt": dt,
                    "steps": round(T_FINAL / dt),
                    "accuracy": run["accuracy"],
                    "seconds_min": min(run["times"]),
                    "seconds_median": float(np.median(run["times"])),
                    "first_call_s": run["first_call_s"],
                    **run["facts"],
                }
            )
            log(
                f"engines {policy:6s} {engine:6s} dt {dt:<8g} x={run['accuracy']:.2e} "
                f"{1e3 * min(run['times']):.2f} ms"
            )
        equal = {}
        for bar in ENGINE_BARS:
            best = {e: fastest_at([p for p in points if p["engine"] == e], bar) for e in ENGINES}
            entry = {e: (None if b is None else {"dt": b["dt"], "seconds_min": b["seconds_min"]})
                     for e, b in best.items()}  # fmt: skip
            for e in ENGINES[1:]:
                if best[e] and best["nodal"]:
                    entry[f"{e}_over_nodal"] = best[e]["seconds_min"] / best["nodal"]["seconds_min"]
            equal[f"{bar:g}"] = entry
        out["policies"][policy] = {
            "points": points,
            "fastest_at_or_below_bar": equal,
            "load_average": load(),
        }
    # Per member of a vmap batch over the initial positions, and the gradient, on the paper
    # run (Case 2); rounds interleave the engines.
    grid = jnp.asarray(position_grid(ENGINE_BATCH))
    reference = js.simulate(engine_scenario("case2", js.SolverSettings(**REFERENCE)))
    ref = np.asarray(reference.error_norms)
    paper_member = int(np.argmin(np.sum((np.asarray(grid) - np.asarray(POSITIONS)) ** 2, 1)))
    batches = {}
    for dt in ENGINE_BATCH_DTS:
        for engine in ENGINES:
            fn = jax.jit(jax.vmap(engine_solver("case2", engine, dt)[0]))
            start = time.perf_counter()
            norms, _ = jax.block_until_ready(fn(grid))
            batches[engine, dt] = {
                "fn": fn,
                "first_call_s": time.perf_counter() - start,
                "accuracy_paper_member": accuracy(norms[paper_member], ref),
                "times": [],
            }
    for _ in range(2):
        for run in batches.values():
            start = time.perf_counter()
            jax.block_until_ready(run["fn"](grid))
            run["times"].append(time.perf_counter() - start)
    for (engine, dt), run in batches.items():
        out["batch"][f"{engine} dt {dt:g}"] = {
            "engine": engine,
            "dt": dt,
            "members": ENGINE_BATCH,
            "per_member_s": min(run["times"]) / ENGINE_BATCH,
            "accuracy_paper_member": run["accuracy_paper_member"],
            "paper_member": np.asarray(grid[paper_member]).tolist(),
            "repeats_s": run["times"],
            "first_call_s": run["first_call_s"],
        }
        log(f"engines batch {engine} dt {dt:g}: {min(run['times']):.3f} s/call")
    costs = {}
    for engine in ENGINES:
        solve = engine_solver("case2", engine, DEFAULT_DT)[0]
        forward = jax.jit(lambda p, solve=solve: solve(p)[1])
        gradient = jax.jit(jax.grad(lambda p, solve=solve: solve(p)[1]))
        jax.block_until_ready((forward(paper_positions), gradient(paper_positions)))
        costs[engine] = (forward, gradient)
    times = {e: {"forward": [], "gradient": []} for e in ENGINES}
    for _ in range(ENGINE_ROUNDS):
        for engine, (forward, gradient) in costs.items():
            for name, fn in (("forward", forward), ("gradient", gradient)):
                start = time.perf_counter()
                jax.block_until_ready(fn(paper_positions))
                times[engine][name].append(time.perf_counter() - start)
    for engine, t in times.items():
        out["gradient"][engine] = {
            "dt": DEFAULT_DT,
            "of": "∫ ||e||^2 dt over both initial positions, reverse mode, a checkpoint per step",
            "forward_min_s": min(t["forward"]),
            "gradient_min_s": min(t["gradient"]),
            "ratio_of_minima": min(t["gradient"]) / min(t["forward"]),
            "value": np.asarray(costs[engine][1](paper_positions)).tolist(),
        }
        log(f"engines gradient {engine}: {out['gradient'][engine]['ratio_of_minima']:.2f}x")
    out["load_average"] = load()
    return out


# ------------------------------------------------------------------------------ summary


def summary(points: list[dict]) -> dict:
    default = next(p for p in points if p["curve"] == "jaxsense default")
    batch = [
        p
        for p in points
        if p["curve"].startswith("jaxsense etdrk4 batch")
        and p["batch"] == BATCH
        and p["setting"]["dt"] == DEFAULT_DT
    ]
    best_batch = min(batch, key=lambda p: p["seconds"]) if batch else None
    scipy_ok = [
        p
        for p in points
        if p["curve"].startswith("SciPy") and p.get("accuracy") is not None and p["accuracy"] <= BAR
    ]
    strongest = min(scipy_ok, key=lambda p: p["seconds"]) if scipy_ok else None
    out = {
        "public_default": (
            f"js.simulate(scenario), no SolverSettings (etdrk4, dt {DEFAULT_DT:g}, exact rule)"
        ),
        "default_accuracy": default["accuracy"],
        "default_single_s": default["seconds"],
        "default_num_steps": default["num_steps"],
    }
    if best_batch is not None:
        out[f"default_per_member_s_batch{BATCH}"] = best_batch["seconds"]
        out["batch_path"] = best_batch["path"]
        out["batch_accuracy (paper member)"] = best_batch["accuracy"]
    if strongest is not None:
        out["scipy_strongest_at_1e-6"] = {
            "curve": strongest["curve"],
            "setting": strongest["setting"],
            "seconds": strongest["seconds"],
            "accuracy": strongest["accuracy"],
        }
        base_s = strongest["seconds"]
        out["ratio_baseline_over_single"] = base_s / default["seconds"]
        if best_batch is not None:
            out["ratio_baseline_over_per_member"] = base_s / best_batch["seconds"]
    if best_batch is not None:
        out["ratio_per_member_over_single"] = best_batch["seconds"] / default["seconds"]
    return out


# ------------------------------------------------------------------------------ output


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_devices": [str(d) for d in jax.devices()],
        "diffrax": diffrax.__version__,
        "equinox": eqx.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
    }


def write_json(report: dict, path: Path) -> None:
    """Atomically: a temporary file in the same directory, then `os.replace`."""
    path.parent.mkdir(exist_ok=True)
    report["elapsed_s"] = time.perf_counter() - STARTED
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(report, indent=1, default=float) + "\n")
    os.replace(tmp, path)


STYLES = {
    "jaxsense etdrk4": ("tab:blue", "o", "-"),
    "jaxsense etdrk4 batch (per member)": ("tab:cyan", "D", "-"),
    "jaxsense lawson4": ("tab:purple", "s", "-"),
    "jaxsense tsit5 [exact]": ("tab:green", "^", "-"),
    "jaxsense tsit5 [gauss]": ("tab:olive", "v", "--"),
    "SciPy LSODA (exact Jacobian)": ("tab:red", "o", "-"),
    "SciPy LSODA (no Jacobian)": ("tab:orange", "s", "--"),
    "SciPy RK45 (no Jacobian)": ("tab:brown", "^", ":"),
}


def label_for(curve: str, pts: list[dict]) -> str:
    s = pts[0]["setting"]
    if "dt" in s and "batch" in s:
        sizes = sorted({p["batch"] for p in pts}, reverse=True)
        finest = min(p["setting"]["dt"] for p in pts)
        coarsest = max(p["setting"]["dt"] for p in pts)
        return f"{curve}, batch {' / '.join(map(str, sizes))}, dt {coarsest:g} … {finest:g}"
    if "dt" in s:
        dts = [p["setting"]["dt"] for p in pts]
        return f"{curve}, dt {max(dts):g} … {min(dts):g}"
    rtols = [p["setting"]["rtol"] for p in pts]
    return f"{curve}, rtol {max(rtols):.0e} … {min(rtols):.0e}"


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = [p for p in report["points"] if p.get("accuracy") is not None and "seconds" in p]
    fig, ax = plt.subplots(figsize=(10, 8.2))
    for curve, (color, marker, line) in STYLES.items():
        pts = [p for p in points if p["curve"] == curve]
        if curve.endswith("(per member)"):
            pts = [p for p in pts if p.get("path") == report["summary"].get("batch_path")]
        if not pts:
            continue
        pts.sort(key=lambda p: p["setting"].get("dt", p["setting"].get("rtol")), reverse=True)
        x = [max(p["accuracy"], 1e-16) for p in pts]
        y = [p["seconds"] for p in pts]
        ax.plot(x, y, line, color=color, marker=marker, ms=7, lw=1.6, label=label_for(curve, pts))
    default = next(p for p in points if p["curve"] == "jaxsense default")
    ax.plot(
        default["accuracy"],
        default["seconds"],
        "*",
        color="gold",
        mec="black",
        ms=22,
        zorder=5,
        label=f"public default: js.simulate(scenario) (etdrk4, dt {DEFAULT_DT:g})",
    )
    ax.annotate(
        f"default\n{default['seconds'] * 1e3:.0f} ms, x = {default['accuracy']:.1e}",
        (default["accuracy"], default["seconds"]),
        xytext=(12, 12),
        textcoords="offset points",
        fontsize=10,
        bbox={"boxstyle": "round", "fc": "white", "ec": "0.6"},
    )
    ax.axvline(BAR, color="0.3", ls="--", lw=1.2)
    ax.text(BAR, 0.98, " 1e-6", transform=ax.get_xaxis_transform(), va="top", fontsize=10)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(
        "accuracy: max over t = 1..10 of |‖e(t)‖ / ‖e_ref(t)‖ − 1|  (ref: Dopri8, rtol 1e-12)",
        fontsize=11,
    )
    ax.set_ylabel("seconds per simulation (wall, median)", fontsize=11)
    ax.grid(True, which="major", alpha=0.4)
    ax.grid(True, which="minor", alpha=0.12)
    cpus = report["machine"]["cpu_count"]
    ax.set_title(
        "Work–precision: paper two-sensor Case 2 (n = 80, T = 10, 201 saves, float64)\n"
        f"CPU only, {cpus} cores (shared), load {report.get('load_average_start')}",
        fontsize=12,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=9, frameon=False)
    fig.text(
        0.01,
        0.005,
        "Each curve runs from its coarsest setting to its finest. jaxsense: exact sensor rule "
        "unless [gauss].\nSciPy (2-point Gauss rule) and tsit5 [gauss] are measured against the "
        "Gauss-rule reference. Batch: seconds per member.",
        fontsize=8,
        color="0.3",
    )
    fig.tight_layout(rect=(0, 0.035, 1, 1))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp.png")
    os.close(fd)
    fig.savefig(tmp, dpi=130)
    plt.close(fig)
    os.replace(tmp, path)


# ------------------------------------------------------------------------------ main


def cost_ratios() -> dict:
    """Gradient and expected-error objective against a forward simulate, in this run.

    Gradient: `jax.grad` of `∫‖e‖²` in gamma and both initial positions (default solver).
    Expected error: `expected_error` (the covariance equation) with q = r = 1e-3, against
    the noise-free default `simulate` of the same scenario: for the fixed sensors (solved
    exactly, save to save) and for a moving open-loop path (time-stepped). Medians of 15 interleaved
    rounds (this shared 2-core VM drifts by ±30 %).
    """
    from jaxsense import Noise, expected_error

    base = make_scenario()

    def cost(gamma, positions):
        s = eqx.tree_at(lambda s: s.policy.gamma, base, gamma)
        s = eqx.tree_at(lambda s: s.sensors.positions, s, positions)
        return js.simulate(s).integrated_squared_error

    args = (jnp.asarray(1.0), jnp.asarray([0.475, 0.525]))
    forward, gradient = jax.jit(cost), jax.jit(jax.grad(cost, argnums=(0, 1)))
    noisy = eqx.tree_at(lambda s: s.noise, base, Noise(1e-3, 1e-3), is_leaf=lambda x: x is None)
    fixed = eqx.tree_at(lambda s: s.policy, noisy, js.FixedGuidance())

    def medians(calls: dict, repeats=15) -> dict:
        # Interleaved: this VM's speed drifts within seconds, so every ratio compares
        # calls made in the same rounds, not one function's 15 runs against another's.
        for fn, a in calls.values():
            jax.block_until_ready(fn(*a))
        times = {name: [] for name in calls}
        for _ in range(repeats):
            for name, (fn, a) in calls.items():
                start = time.perf_counter()
                jax.block_until_ready(fn(*a))
                times[name].append(time.perf_counter() - start)
        return {name: float(np.median(t)) for name, t in times.items()}

    # A moving open-loop path (11 knots, speeds up to 0.1): its covariance is time-stepped.
    knots = 0.1 * np.sin(np.linspace(0.0, 3.0, 11))[None] * np.array([[1.0], [-1.0]])
    path = eqx.tree_at(lambda s: s.policy, noisy, js.OpenLoopGuidance(knots, 0.2))

    def expected_path(positions, solver=None):
        s = eqx.tree_at(lambda s: s.sensors.positions, path, positions)
        if solver is not None:
            s = eqx.tree_at(lambda s: s.solver, s, js.SolverSettings(solver))
        return expected_error(s).integrated_expected_error

    def expected(positions):
        s = eqx.tree_at(lambda s: s.sensors.positions, fixed, positions)
        return expected_error(s).integrated_expected_error

    def realised(positions):
        s = eqx.tree_at(lambda s: s.sensors.positions, fixed, positions)
        return js.simulate(eqx.tree_at(lambda s: s.noise, s, None)).integrated_squared_error

    positions = args[1]
    # The default (fixed-step) covariance solves and their gradients in both positions,
    # and the previous engine (Tsit5 in the nodal basis) on the moving path, in the same
    # run (fixed sensors are solved exactly whatever the solver).
    t = medians(
        {
            "forward": (forward, args),
            "gradient": (gradient, args),
            "simulate": (jax.jit(realised), (positions,)),
            "expected": (jax.jit(expected), (positions,)),
            "expected_grad": (jax.jit(jax.grad(expected)), (positions,)),
            "path": (jax.jit(expected_path), (positions,)),
            "path_grad": (jax.jit(jax.grad(expected_path)), (positions,)),
        }
    )
    t_forward, t_gradient, t_simulate = t["forward"], t["gradient"], t["simulate"]
    t_expected, t_expected_grad = t["expected"], t["expected_grad"]
    t_path, t_path_grad = t["path"], t["path_grad"]
    tsit5 = jax.jit(lambda p: expected_path(p, "tsit5"))
    t_path_tsit5 = medians({"tsit5": (tsit5, (positions,))}, repeats=3)["tsit5"]
    out = {
        "forward_s": t_forward,
        "gradient_s": t_gradient,
        "gradient_over_forward": t_gradient / t_forward,
        "simulate_fixed_sensors_s": t_simulate,
        "expected_error_fixed_sensors_s": t_expected,
        "expected_error_over_simulate": t_expected / t_simulate,
        "expected_error_gradient_s": t_expected_grad,
        "expected_error_gradient_over_forward": t_expected_grad / t_expected,
        "expected_error_moving_path_s": t_path,
        "expected_error_moving_path_over_simulate": t_path / t_simulate,
        "expected_error_moving_path_gradient_over_forward": t_path_grad / t_path,
        "expected_error_moving_path_tsit5_s": t_path_tsit5,
        "expected_error_moving_path_tsit5_over_simulate": t_path_tsit5 / t_simulate,
    }
    log(f"cost ratios: {out}")
    return out


def main() -> dict:
    json_path = RESULTS / f"{NAME}.json"
    png_path = RESULTS / f"{NAME}.png"
    if COST_RATIOS_ONLY:
        out = {"what": "cost_ratios() of work_precision.py alone (--cost-ratios)"}
        out |= {"date": time.strftime("%Y-%m-%d"), "machine": machine()}
        out |= {"load_average_1min": os.getloadavg()[0], **cost_ratios()}
        (RESULTS / "cost_ratios.json").write_text(json.dumps(out, indent=1) + "\n")
        return out
    if ENGINES_ONLY:
        out = {"what": "engines() of work_precision.py (--engines)", "quick": QUICK}
        out |= {"machine": machine(), "load_average_start": load()}
        out |= {"reference": REFERENCE, "accuracy_metric": "as work_precision.json"}
        out |= engines()
        out["load_average_end"] = load()
        write_json(out, RESULTS / ("engines_quick.json" if QUICK else "engines.json"))
        return out
    if PLOT_ONLY:
        plot(json.loads(json_path.read_text()), png_path)
        return {}
    report = {
        "problem": "paper two-sensor Case 2: Scenario(sensors=Sensors([0.475, 0.525]), "
        "policy=LyapunovGuidance(1.0), t_final=10.0), n = 80, 201 saves, float64",
        "accuracy_metric": "max over save indices 20, 40, ..., 200 (t = 1..10) of "
        "|‖e(t)‖/‖e_ref(t)‖ - 1|; ref: jaxsense dopri8 rtol 1e-12 atol 1e-14, same sensor rule "
        "(SciPy: the gauss rule)",
        "timing": "jaxsense single: median of 5-7 warm runs after a compiling call; SciPy: "
        "median of 3 when under 1 s, else 1 run; batch: one timed call after a first call "
        "(compile + warm-up run), divided by the batch size",
        "quick": QUICK,
        "machine": machine(),
        "load_average_start": load(),
        "points": [],
    }
    log("references")
    refs = references()
    report["references"] = {rule: public(refs[rule]) for rule in ("exact", "gauss")} | {
        k: v for k, v in refs.items() if k not in ("exact", "gauss")
    }
    log("jaxsense single runs")
    report["points"] += jaxsense_single_curves(refs)
    report["summary"] = summary(report["points"])
    write_json(report, json_path)
    log("SciPy")
    report["points"] += scipy_curves(refs["gauss"]["_trajectory"].error_norms)
    report["summary"] = summary(report["points"])
    write_json(report, json_path)
    log("batches")
    report["points"] += batch_curves(refs["exact"]["_trajectory"].error_norms)
    report["summary"] = summary(report["points"])
    log("gradient and expected-error costs")
    report["cost_ratios"] = cost_ratios()
    report["load_average_end"] = load()
    write_json(report, json_path)
    plot(report, png_path)
    print(json.dumps(report["summary"], indent=1))
    log("done")
    return report


if __name__ == "__main__":
    main()
