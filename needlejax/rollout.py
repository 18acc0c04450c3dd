"""Rollouts: the motion model integrated with diffrax under piecewise-constant bevel.

Two paths share one code path and differ only in their step-size control:

- `Adaptive` — Tsit5 with a PID controller (the thesis used ode45): the accurate path.
- `FixedStep` — classical RK4 with a fixed number of steps per segment, stepped by a
  `lax.scan`: the fast path for large batches. Under `vmap`, diffrax's adaptive-ready
  while loop costs 1.5–2× on the XLA CPU runtime for fixed steps; a scan of known length
  does not (measured in `benchmarks/rollout.py`, with its error against `Adaptive`).

Write one trajectory, batch with `jax.vmap` (over entries, controls, needle or map
parameters). Inside jit nothing raises: a `status` says ok / singular map / max steps.
"""

from collections.abc import Sequence
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from ._custom_types import Configuration, ScalarLike, TissueMap
from .kinematics import Needle, canonical_rate, canonical_rate_and_determinant, to_real
from .tissue import determinant, jacobian

OK = 0
SINGULAR_MAP = 1
MAX_STEPS = 2
SOLVER_FAILED = 3
STATUS_NAMES = ("ok", "singular_map", "max_steps", "solver_failed")
"""Status codes returned inside jit, by index; the command line prints these names."""


class Adaptive(eqx.Module):
    """The accurate path: Tsit5 with a PID step-size controller.

    `saves` points are kept per segment (evenly spaced in time); `max_steps` bounds the
    steps per segment. `adjoint` is diffrax's: use `diffrax.ForwardMode()` for
    `jax.jacfwd`/`jax.jvp`, the default for `jax.grad`/`jax.jacrev`.
    """

    rtol: float = 1e-10
    atol: float = 1e-10
    saves: int = eqx.field(static=True, default=200)
    max_steps: int = eqx.field(static=True, default=65536)
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint()


class FixedStep(eqx.Module):
    """The fast path: RK4 with `steps` equal steps per segment, every step end saved.

    A singular map is detected at the RK stages: the rollout stops at the start of the first
    step one of whose stages met det J ≤ threshold, and reports that time and place (the
    adaptive path finds the root itself).
    Works with every JAX transformation, forward and reverse mode alike.
    """

    steps: int = eqx.field(static=True, default=64)

    @property
    def saves(self) -> int:
        return self.steps


Solver = Adaptive | FixedStep


class Controls(NamedTuple):
    """Piecewise-constant controls: segment `i` runs bevel `bevel[i]` (±1) for
    `duration[i]` seconds."""

    bevel: Float[Array, " segments"]
    duration: Float[Array, " segments"]


def controls(segments: Sequence[tuple[float, float]]) -> Controls:
    """`Controls` from a sequence of `(bevel, duration)` pairs."""
    bevel, duration = zip(*segments, strict=True)
    return Controls(jnp.asarray(bevel, dtype=float), jnp.stack([jnp.asarray(d) for d in duration]))


class Endpoint(NamedTuple):
    """Where a rollout ended: the final time, both configurations, and its status."""

    t: Float[Array, ""]
    canonical: Configuration
    real: Configuration
    status: Int[Array, ""]
    """An index into `STATUS_NAMES`; on `singular_map`, `t` and `canonical` are where the
    map stopped being a diffeomorphism."""


class Trajectory(NamedTuple):
    """A whole rollout, at `m = 1 + segments × saves` saved times.

    Points after an early stop are flagged by `valid = False` and hold the stop state.
    """

    t: Float[Array, " m"]
    """Saved times, s."""
    canonical: Float[Array, "m 3"]
    """Canonical configurations `(x_c, y_c, θ_c)`."""
    real: Float[Array, "m 3"]
    """Real configurations `(x_r, y_r, θ_r)` (thesis 3.6)."""
    bevel: Float[Array, " m"]
    """The bevel of the segment that led to each point."""
    valid: Bool[Array, " m"]
    status: Int[Array, ""]
    insertion_length: Float[Array, " m"]
    """`L(t)`, cm: the length of the needle body at each saved time, what the driver pushed."""
    canonical_curvature: Float[Array, " m"]
    """Curvature of the canonical tip trace, 1/cm."""
    real_curvature: Float[Array, " m"]
    """Curvature of the real tip trace, 1/cm."""
    body: Float[Array, "m 2"]
    """The needle body in real space at the final time: `psi(p_c(τ), t_end)` at saved `τ`."""
    body_curvature: Float[Array, " m"]
    """Curvature along that body, 1/cm."""

    @property
    def endpoint(self) -> Endpoint:
        return Endpoint(self.t[-1], self.canonical[-1], self.real[-1], self.status)


def _result_status(result):
    return jnp.select(
        [
            result == diffrax.RESULTS.successful,
            result == diffrax.RESULTS.event_occurred,
            result == diffrax.RESULTS.max_steps_reached,
        ],
        [OK, SINGULAR_MAP, MAX_STEPS],
        SOLVER_FAILED,
    ).astype(jnp.int32)


def _rollout(psi, needle, ctrl, entry, t0, solver, min_determinant, save):
    """Integrate segment after segment (a `lax.scan`, so segment count costs no compile)."""
    entry = jnp.asarray(entry)
    dtype = entry.dtype
    t0 = jnp.asarray(t0, dtype=dtype)
    ctrl = Controls(jnp.asarray(ctrl.bevel, dtype), jnp.asarray(ctrl.duration, dtype))
    term = diffrax.ODETerm(lambda t, q, args: canonical_rate(psi, args[0], args[1], q, t))

    def margin(t, y, args, **kwargs):
        # In the default float dtype: diffrax's event root-find pairs it with a Python 0.0.
        return (determinant(psi, y[:2], t) - min_determinant).astype(jnp.result_type(float))

    def adaptive_segment(q, t, duration, needle_bevel):
        t_end = t + duration
        # The last save is t_end itself, bit for bit: diffrax checks ts ≤ t1.
        ts = jnp.clip(t + duration * fractions, t, t_end).at[-1].set(t_end)
        sol = diffrax.diffeqsolve(
            term, diffrax.Tsit5(), t, t_end, None, q, args=needle_bevel,
            saveat=diffrax.SaveAt(ts=ts, t1=True) if save else diffrax.SaveAt(t1=True),
            stepsize_controller=diffrax.PIDController(rtol=solver.rtol, atol=solver.atol),
            event=diffrax.Event(margin, optx.Newton(rtol=solver.rtol, atol=solver.atol), direction=False),
            max_steps=solver.max_steps, throw=False, adjoint=solver.adjoint,
        )  # fmt: skip
        # After an event diffrax writes the final (t1) save in the next slot, then inf.
        last = jnp.sum(jnp.isfinite(sol.ts)) - 1
        ts, ys = sol.ts[:-1], sol.ys[:-1]
        return sol.ys[last], sol.ts[last], _result_status(sol.result), (ts, ys, jnp.isfinite(ts))

    def fixed_segment(q, t, duration, needle_bevel):
        h = duration / solver.steps

        def rate(s, y):
            return canonical_rate_and_determinant(psi, needle_bevel[0], needle_bevel[1], y, s)

        def rk4(carry, i):
            y, s, status = carry
            k1, d1 = rate(s, y)
            k2, d2 = rate(s + h / 2, y + h / 2 * k1)
            k3, d3 = rate(s + h / 2, y + h / 2 * k2)
            k4, d4 = rate(s + h, y + h * k3)
            # A stage that met det J ≤ threshold spoils the step: stop before it.
            moving = (status == OK) & (jnp.minimum(jnp.minimum(d1, d2), jnp.minimum(d3, d4)) > min_determinant)
            y = jnp.where(moving, y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), y)
            s = jnp.where(moving, t + (i + 1) * h, s)  # from t, not s + h: no drift
            status = jnp.where(moving | (status != OK), status, SINGULAR_MAP)
            return (y, s, status), (s, y, moving) if save else None

        carry = (q, t, jnp.int32(OK))
        (q, t, status), saved = jax.lax.scan(rk4, carry, jnp.arange(solver.steps, dtype=dtype))
        status = jnp.where((status == OK) & (margin(t, q, None) <= 0), SINGULAR_MAP, status)
        return q, t, status.astype(jnp.int32), saved

    integrate = adaptive_segment if isinstance(solver, Adaptive) else fixed_segment
    fractions = jnp.arange(1, solver.saves + 1, dtype=dtype) / solver.saves

    def segment(carry, control):
        q, t, status = carry
        bevel, duration = control
        # After an early stop the remaining segments run for no time and change nothing.
        running = status == OK
        q_next, t_next, segment_status, saved = integrate(q, t, jnp.where(running, duration, 0.0), (needle, bevel))
        q, t = jnp.where(running, q_next, q), jnp.where(running, t_next, t)
        status = jnp.where(running, segment_status, status)
        if save:
            ts, ys, ok = saved
            saved = (ts, ys, ok & running)
        return (q, t, status), saved

    entry_status = jnp.where(margin(t0, entry, None) > 0, OK, SINGULAR_MAP).astype(jnp.int32)
    (q, t, status), saved = jax.lax.scan(segment, (entry, t0, entry_status), tuple(ctrl))
    return q, t, status, saved


def simulate_endpoint(
    psi: TissueMap,
    needle: Needle,
    ctrl: Controls,
    entry: Configuration,
    t0: ScalarLike = 0.0,
    solver: Solver = FixedStep(),
    min_determinant: float = 1e-9,
) -> Endpoint:
    """Roll out `ctrl` from canonical `entry` at time `t0` (s) and return only the end.

    This is the batch workhorse: `jax.vmap` it over entries, controls or parameters. The
    default solver is the fast fixed-step path. A Jacobian whose determinant falls to
    `min_determinant` (≈ 0: singular or orientation-reversing) ends the rollout with status
    `singular_map` at that time and place.
    """
    q, t, status, _ = _rollout(psi, needle, ctrl, entry, t0, solver, min_determinant, False)
    return Endpoint(t, q, to_real(psi, q, t), status)


def _flow_jet(psi, needle, bevel, q, t):
    """Rate and acceleration of the canonical configuration along the flow."""

    def rate(q_, t_):
        return canonical_rate(psi, needle, bevel, q_, t_)

    qdot = rate(q, t)
    return qdot, jax.jvp(rate, (q, t), (qdot, jnp.ones_like(t)))[1]


def _curvature(velocity, acceleration):
    cross = velocity[0] * acceleration[1] - velocity[1] * acceleration[0]
    return cross / jnp.hypot(velocity[0], velocity[1]) ** 3


def _describe(psi, needle, t, canonical, bevel):
    """Curvatures, insertion lengths and the final body from the saved states."""
    jets = jax.vmap(lambda b, q, s: _flow_jet(psi, needle, b, q, s))(bevel, canonical, t)
    qdot, qddot = jets

    def real_jet(q, s, qd, qdd):
        def real_velocity(q_, s_, qd_):
            return jax.jvp(lambda a, b: to_real(psi, a, b), (q_, s_), (qd_, jnp.ones_like(s_)))[1]

        vel, acc = jax.jvp(real_velocity, (q, s, qd), (qd, jnp.ones_like(s), qdd))
        return _curvature(vel, acc)

    real_curvature = jax.vmap(real_jet)(canonical, t, qdot, qddot)
    canonical_curvature = jax.vmap(_curvature)(qdot, qddot)

    def body_speed(p, pdot, at):
        J = jacobian(psi, p, at)
        return jnp.hypot(*(J @ pdot))

    # L(t_j) = ∫_{t0}^{t_j} |J(p_c(τ), t_j) ṗ_c(τ)| dτ, by the trapezoid rule on saved τ.
    speeds = jax.vmap(lambda at: jax.vmap(lambda p, pd: body_speed(p, pd, at))(canonical[:, :2], qdot[:, :2]))(t)
    pieces = 0.5 * (speeds[:, 1:] + speeds[:, :-1]) * jnp.diff(t)[None, :]
    cumulative = jnp.concatenate([jnp.zeros_like(t)[:, None], jnp.cumsum(pieces, axis=1)], axis=1)
    insertion_length = jnp.diagonal(cumulative)

    t_end = t[-1]

    def body_point(q, qd, qdd):
        p, pd, pdd = q[:2], qd[:2], qdd[:2]
        point, tangent = jax.jvp(lambda p_: psi(p_, t_end), (p,), (pd,))
        bend = jax.jvp(lambda p_, v_: jacobian(psi, p_, t_end) @ v_, (p, pd), (pd, pdd))[1]
        return point, _curvature(tangent, bend)

    body, body_curvature = jax.vmap(body_point)(canonical, qdot, qddot)
    return insertion_length, canonical_curvature, real_curvature, body, body_curvature


class TipPath(NamedTuple):
    """The canonical tip at `m = 1 + segments × saves` saved times, nothing derived: what a
    planner's propagator needs. Points after an early stop hold the stop state and
    `valid = False`."""

    t: Float[Array, " m"]
    canonical: Float[Array, "m 3"]
    bevel: Float[Array, " m"]
    valid: Bool[Array, " m"]
    status: Int[Array, ""]


def simulate_path(
    psi: TissueMap,
    needle: Needle,
    ctrl: Controls,
    entry: Configuration,
    t0: ScalarLike = 0.0,
    solver: Solver = FixedStep(),
    min_determinant: float = 1e-9,
) -> TipPath:
    """Roll out `ctrl` from canonical `entry` at time `t0` (s), keeping every saved state
    (each fixed step, or `saves` per segment) but computing nothing more."""
    q_end, t_end, status, (ts, ys, ok) = _rollout(psi, needle, ctrl, entry, t0, solver, min_determinant, True)
    entry = jnp.asarray(entry)
    t = jnp.concatenate([jnp.asarray(t0, entry.dtype)[None], ts.reshape(-1)])
    canonical = jnp.concatenate([entry[None], ys.reshape(-1, 3)])
    bevel = jnp.concatenate([ctrl.bevel[:1], jnp.repeat(jnp.asarray(ctrl.bevel), solver.saves)]).astype(entry.dtype)
    valid = jnp.concatenate([jnp.ones(1, bool), ok.reshape(-1)])
    t = jnp.where(valid, t, t_end)
    canonical = jnp.where(valid[:, None], canonical, q_end)
    return TipPath(t, canonical, bevel, valid, status)


def simulate(
    psi: TissueMap,
    needle: Needle,
    ctrl: Controls,
    entry: Configuration,
    t0: ScalarLike = 0.0,
    solver: Solver = Adaptive(),
    min_determinant: float = 1e-9,
) -> Trajectory:
    """Roll out `ctrl` from canonical `entry` at time `t0` (s): the whole `Trajectory`.

    Computes both spaces at every saved time, insertion length, tip-trace curvatures and the
    body at the end; `O(m²)` work for the insertion length, so batch `simulate_endpoint`
    when only ends are needed. The default solver is the accurate adaptive path.
    """
    path = simulate_path(psi, needle, ctrl, entry, t0, solver, min_determinant)
    real = jax.vmap(lambda q, s: to_real(psi, q, s))(path.canonical, path.t)
    extras = _describe(psi, needle, path.t, path.canonical, path.bevel)
    return Trajectory(path.t, path.canonical, real, path.bevel, path.valid, path.status, *extras)


def needle_body(psi: TissueMap, trajectory: Trajectory, t: ScalarLike) -> tuple[Float[Array, "m 2"], Bool[Array, " m"]]:
    """The needle body in real space at time `t` (s): `psi(p_c(τ), t)` for the saved `τ ≤ t`.

    Returns the points and a mask of those inserted by `t` (masked points repeat the tip).
    """
    inserted = trajectory.valid & (trajectory.t <= t)
    last = jnp.max(jnp.where(inserted, jnp.arange(inserted.shape[0]), 0))
    points = jax.vmap(lambda q: psi(q[:2], t))(trajectory.canonical)
    return jnp.where(inserted[:, None], points, points[last]), inserted
