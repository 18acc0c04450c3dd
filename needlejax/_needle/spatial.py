"""The bevel-tip needle in 3D tissue that moves: the thesis's construction one dimension up
(`docs/model3d.md`).

The canonical state is `q_c = (p_c, t_c, b_c)` in R⁹: the tip position (cm), its tangent
(unit length in canonical space) and a bevel vector, of which only the direction of the real
`P⊥(t_r) J b_c` matters. Relative to the tissue, in real space, the tip advances at speed `v`
along `t_r = J t_c/|J t_c|` and turns towards `n_r = normalize(P⊥(t_r) J b_c)` at rate `κ v`;
a spin `ω` turns `n_r` about `t_r`. A map acting in the x–y plane, with `t_c` and `b_c` in
that plane and no spin, gives the thesis's planar model exactly.

`Needle` is an `AbstractNeedle`: every rollout (`simulate`, `simulate_endpoint`,
`simulate_path`, `propagate`) takes it as it takes the planar `Needle`. The 3×3 algebra is
written out on scalars (`J⁻¹` by its cofactor rows), which XLA fuses under `vmap`.
"""

from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._custom_types import Point, Scalar, ScalarLike, State, TissueMap
from .._errors import InputError, as_numbers, concrete, finite
from .._layout import barrier, layout, one_evaluation
from .._results import Endpoint, TipPath
from .._tissue import components
from ._bevel_tip import check_needle, perturbed_durations, refuse_noise, with_curvature_noise
from ._body import _length, _piece_starts
from ._controls import curvature_scale
from ._frame import (
    _add,
    _columns,
    _cross,
    _dot,
    _frame,
    _inverse,
    _jet,
    _perpendicular,
    _scale,
    _state,
    _sub,
    tangent_basis,
    unit_vector,
)
from .base import AbstractNeedle, check_durations, check_duty

# The model's public names (`nj.planar`, `nj.spatial`): the rest are its helpers.
__all__ = ["Controls", "Needle", "Trajectory", "controls", "curvature_and_torsion", "describe", "entry_state"]


class Controls(NamedTuple):
    """Piecewise-constant controls of the 3D needle: segment `i` turns the bevel by `roll[i]`
    at its start, then inserts for `duration[i]` seconds spinning at `spin[i]`; `insert = 0`
    makes it a pause (the needle at rest in the tissue, the tissue moving on); `duty[i]`
    duty-cycles it (the curvature `κ·(1 − duty)`, the fast-spin limit)."""

    roll: Float[Array, " segments"]
    """`φ`, rad: the instant turn of the bevel about the tangent at the segment's start."""
    spin: Float[Array, " segments"]
    """`ω`, rad/s: the bevel's turning rate about the tangent during the segment."""
    duration: Float[Array, " segments"]
    """Seconds per segment (0 runs nothing)."""
    insert: Float[Array, " segments"]
    """1 while inserting, 0 during a pause."""
    duty: Float[Array, " segments"] | None = None
    """The fraction of each segment spent spinning fast, in [0, 1]: the tip follows an arc
    of curvature `κ·(1 − duty)` (`docs/model3d.md`, "Duty cycling"); `None` is 0
    throughout. A segment cannot both spin (`spin ≠ 0`) and be duty-cycled."""

    @property
    def inserting(self) -> Bool[Array, " segments"]:
        """Whether each segment inserts the needle (not a pause)."""
        return self.insert != 0


def controls(segments: Sequence[tuple[ArrayLike, ...]]) -> Controls:
    """`Controls` from `(roll, spin, duration)` triples, or `(roll, spin, duration, duty)`
    quadruples (duty cycled), all inserting.

    Args:
        segments: `(roll rad, spin rad/s, duration s)` or `(roll, spin, duration, duty)` per
            segment, all of one kind.

    Returns:
        The stacked `Controls` (its `duty` `None` for triples).
    """
    sizes = {len(segment) for segment in segments}
    if not sizes <= {3, 4} or len(sizes) != 1:
        raise InputError(
            "spatial.controls: segments",
            "all (roll, spin, duration) triples or all (roll, spin, duration, duty)",
            sorted(sizes),
        )
    columns = [jnp.stack([jnp.asarray(v, dtype=float) for v in column]) for column in zip(*segments)]
    duty = columns[3] if len(columns) == 4 else None
    return Controls(*columns[:3], jnp.ones_like(columns[2]), duty)


def entry_state(position: ArrayLike, direction: ArrayLike, bevel: ArrayLike) -> State:
    """The canonical state `(p_c, t_c, b_c)` of an entry.

    Args:
        position: `p_c`, cm.
        direction: the canonical tangent; normalised here.
        bevel: the side the needle curves towards; its part perpendicular to the real tangent
            is what counts.

    Returns:
        The 9-vector state.

    Raises:
        InputError: for a concrete position, direction or bevel that is not three finite
            numbers, a zero direction, or a bevel with no part perpendicular to the direction
            (no side to curve towards). Traced values pass.
    """
    parts = {}
    for name, value in (("position", position), ("direction", direction), ("bevel", bevel)):
        vector = jnp.asarray(as_numbers(f"entry_state: {name}")(value), dtype=float)
        if vector.shape != (3,):
            raise InputError(f"entry_state: {name}", "three numbers (x, y, z)", f"shape {vector.shape}")
        finite(f"entry_state: {name}", vector)
        parts[name] = vector
    direction, bevel = parts["direction"], parts["bevel"]
    d, b = concrete(direction), concrete(bevel)
    if d is not None and not np.linalg.norm(d) > 0:
        raise InputError("entry_state: direction", "a nonzero direction", d)
    if d is not None and b is not None:
        unit = d / np.linalg.norm(d)
        side = b - (b @ unit) * unit
        if not np.linalg.norm(side) > 1e-9 * max(np.linalg.norm(b), 1.0):
            raise InputError("entry_state: bevel", "a bevel with a part perpendicular to the direction", b)
    return jnp.concatenate([parts["position"], direction / jnp.linalg.norm(direction), bevel])


# --- 3-vector algebra on tuples of scalars ---------------------------------------------------
# Vectors are tuples of three scalars and matrices tuples of columns: under vmap every
# operation is element-wise on the batch, which XLA fuses like a hand-written kernel
# (slices and stacks of (N, 3) arrays run ~2x slower, benchmarks/rollout.py).


class Needle(AbstractNeedle):
    """The bevel-tip needle in 3D (`docs/model3d.md`).

    State `(p_c, t_c, b_c)` (cm; unit; gauge), control `Controls(roll, spin, duration,
    insert, duty)`. A roll costs a pause of `rotation_time·|φ|/π` seconds when `rotation_time > 0`:
    `with_pauses` puts those pauses into a control sequence.

    Args:
        curvature: `κ`, 1/cm: curvature of the arc the tip follows relative to the tissue.
        speed: `v`, cm/s: insertion speed relative to the tissue, in real space.
        rotation_time: s: the pause a half turn (π) of the bevel takes (default 0).
    """

    curvature: Array = eqx.field(converter=as_numbers("Needle.curvature"))
    """`κ`, 1/cm."""
    speed: Array = eqx.field(converter=as_numbers("Needle.speed"))
    """`v`, cm/s."""
    rotation_time: Array = eqx.field(converter=as_numbers("Needle.rotation_time"), default=0.0)
    """The pause a roll of π takes, s."""
    state_size: ClassVar[int] = 9
    """`(p_c, t_c, b_c)`."""

    def __check_init__(self):
        check_needle(self)

    def check_controls(self, controls: Any, where: str) -> None:
        """Refuse concrete controls this model cannot run: a negative duration, an `insert`
        other than 0 or 1, or a roll or spin that is not finite.

        Args:
            controls: the spatial `Controls`.
            where: the function checking, for the message.

        Raises:
            InputError: naming the field.
        """
        if not isinstance(controls, Controls):
            raise InputError(
                f"{where}: controls",
                "the spatial needle's Controls(roll, spin, duration, insert, duty)",
                type(controls).__name__,
            )
        check_durations(controls.duration, f"{where}: controls.duration")
        finite(f"{where}: controls.roll", controls.roll)
        finite(f"{where}: controls.spin", controls.spin)
        insert = concrete(controls.insert)
        if insert is not None and not np.all(np.isin(insert, (0.0, 1.0))):
            raise InputError(f"{where}: controls.insert", "0 (a pause) or 1 (inserting)", insert)
        check_duty(controls.duty, f"{where}: controls.duty")
        spin = concrete(controls.spin)
        duty = None if controls.duty is None else concrete(controls.duty)
        if spin is not None and duty is not None and np.any((spin != 0) & (duty > 0)):
            segment = int(np.flatnonzero((spin != 0) & (duty > 0))[0])
            raise InputError(
                f"{where}: controls.duty",
                "no duty on a spinning segment (spin ≠ 0): one or the other",
                f"segment {segment}",
            )

    def rate(self, psi: TissueMap, control: Any, q: State, t: ScalarLike) -> tuple[State, Scalar]:
        # The state as nine scalars, and the map evaluated at a fresh stack of the position's
        # coordinates each time: reverse mode then sums cotangents scalar by scalar, where
        # slices of one (9,) state summed padded (9,)- and (3,)-vectors in kernels that read
        # every saved residual (the gradient 1.5-2x slower; benchmarks/check.py).
        coordinates = components(q)
        p, tangent, bevel = coordinates[:3], coordinates[3:6], coordinates[6:9]
        t_c, b_c = jnp.stack(tangent), jnp.stack(bevel)

        def second(direction):  # D²psi[t_c, direction] = D_pJ[t_c] direction
            def first(p_):
                return jax.jvp(lambda r: psi(r, t), (p_,), (direction,))[1]

            return components(jax.jvp(first, (jnp.stack(p),), (t_c,))[1])

        # For a few states a step (`_layout.py`): the derivatives in one nested jvp over a grid
        # of directions (so too for a costly map), the frame and the state each in one kernel.
        grid = layout() == "few"
        if one_evaluation(psi):
            derivatives = _jet(psi, jnp.stack(p), t, t_c, b_c)
        else:
            derivatives = (_columns(psi, p, t), second(t_c), second(b_c))
        # Materialised once: XLA-CPU would otherwise copy the map's derivatives (an exp, a sin)
        # into every consumer's fusion, 2x the time (benchmarks/rollout.py, 3D table).
        columns, bend_t, bend_b = barrier(derivatives)
        inverse, det = _inverse(columns)
        if grid:  # the frame's eight numbers in one kernel, not six (87 kernels an RK4 step, not 95)
            frame = jax.tree.leaves(_frame(columns, tangent, bevel))
            packed = components(barrier(jnp.stack(frame)))
            length, t_r, width, n_r = packed[0], packed[1:4], packed[4], packed[5:8]
        else:
            length, t_r, width, n_r = barrier(_frame(columns, tangent, bevel))
        kv = self.curvature * self.speed * curvature_scale(control)  # duty cycling: κ·(1 − duty)
        step = self.speed / length
        a = inverse(_sub(_scale(length * kv, n_r), _scale(step, _perpendicular(t_r, bend_t))))
        tdot = _sub(a, _scale(_dot(tangent, a), tangent))  # keeps |t_c| = 1
        turn = _add(_scale(-kv, t_r), _scale(control.spin, _cross(t_r, n_r)))
        bdot = inverse(_sub(_scale(width, turn), _scale(step, bend_b)))
        # insert = 0 is a pause: not inserted, the tip holds its canonical state. Materialised
        # as one array: its nine components share the frame and J⁻¹, which XLA-CPU otherwise
        # recomputes in each component's fusion when a fixed-step method reads them one by one
        # (2.3x the hand-fused kernel's time at N = 10⁵, against 1.2x; benchmarks/rollout.py).
        return barrier(_state(_scale(step, tangent), tdot, bdot, grid=grid) * control.insert), det

    def position_rate(self, psi: TissueMap, control: Any, q: State, t: ScalarLike) -> Point:
        """`ṗ_c = v t_c/|J t_c|` while inserting (0 in a pause): the rate's first three
        components, from `J` alone (the whole rate needs `D²psi` too).

        Args:
            psi: the tissue map.
            control: one segment's `Controls`.
            q: canonical state `(p_c, t_c, b_c)`.
            t: time, s.

        Returns:
            `dp_c/dt`, cm/s.
        """
        tangent = components(q[3:6])
        length = _frame(_columns(psi, components(q[:3]), t), tangent, components(q[6:9]))[0]
        return jnp.stack(_scale(self.speed / length, tangent)) * control.insert

    def to_real(self, psi: TissueMap, q: State, t: ScalarLike) -> State:
        """`(p_r, t_r, n_r)`: the real position, unit tangent and unit bevel direction.

        Args:
            psi: the tissue map.
            q: canonical state `(p_c, t_c, b_c)`.
            t: time, s.

        Returns:
            The real configuration, 9 numbers (cm; unit; unit).
        """
        p = q[:3]
        _, t_r, _, n_r = _frame(_columns(psi, p, t), components(q[3:6]), components(q[6:9]))
        return jnp.concatenate([psi(p, t), jnp.stack(t_r), jnp.stack(n_r)])

    def position(self, q: State) -> Point:
        return q[:3]

    def sides(self, rolls: int | None) -> np.ndarray:
        """The rolls `φ_k = 2πk/rolls`, `k = 0 … rolls − 1`, wrapped to (−π, π]: `φ₀ = 0`
        keeps the bevel.

        Args:
            rolls: children per expansion (default 4).

        Returns:
            The rolls, rad.
        """
        rolls = 4 if rolls is None else rolls
        if isinstance(rolls, bool) or not isinstance(rolls, int) or not 1 <= rolls <= 64:
            raise InputError("PlannerConfig.rolls", "an integer from 1 to 64 (children per expansion)", rolls)
        turns = 2 * np.arange(rolls) / rolls  # in half turns: k = rolls/2 is exactly 1
        return np.pi * np.where(turns > 1, turns - 2, turns)

    def side_control(self, side: Any, duration: Any, duty: Any = None) -> Controls:
        side = jnp.asarray(side)
        return Controls(side, jnp.zeros_like(side), duration, jnp.ones_like(side), duty)

    def continues(self, previous: Any, side: Any) -> Any:
        return side == 0  # no roll: the same bevel, inserting on

    def plan_controls(self, side: Any, duration: Any, pause: Any, duty: Any = None) -> Controls:
        side = jnp.where(pause, 0.0, side)
        return Controls(side, jnp.zeros_like(side), duration, jnp.where(pause, 0.0, 1.0).astype(side.dtype), duty)

    def perturb(self, noise: Any, draws: Any, controls: Any, entry: State) -> tuple["Needle", Controls, State]:
        """The curvature, the entry point, the entry direction `d ← normalize(d +
        direction_sd·(z₁e₁ + z₂e₂))` (`e₁` along the bevel's part normal to `d`, `e₂ = d ×
        e₁`), each inserting segment's duration and each nonzero roll, perturbed
        (`AbstractNeedle.perturb`).

        Args:
            noise: the standard deviations (`Noise`; `angle_sd` is the planar needle's).
            draws: one sample's standard normals.
            controls: the spatial `Controls`.
            entry: `(p_c, t_c, b_c)`.

        Returns:
            `(needle, controls, entry)` of the sample.
        """
        refuse_noise(noise, ("angle_sd",), "a planar insertion")
        position = entry[:3] + noise.entry_sd * draws.entry
        direction, bevel = entry[3:6], entry[6:9]
        e1, e2 = tangent_basis(direction, bevel)  # the basis `entry.direction`'s cone uses
        turned = unit_vector(direction + noise.direction_sd * (draws.direction[0] * e1 + draws.direction[1] * e2))
        # Without noise the direction as given, not renormalised (1 ulp away).
        entry = jnp.concatenate([position, jnp.where(noise.direction_sd > 0, turned, direction), bevel])
        controls, inserting, picked = perturbed_durations(noise, draws, controls)
        rolled = inserting & (controls.roll != 0)
        controls = controls._replace(
            roll=jnp.where(rolled, controls.roll + noise.roll_sd * draws.roll[picked], controls.roll)
        )
        return with_curvature_noise(self, noise, draws), controls, entry

    def rotation_pause(self, previous: Any, control: Any) -> Scalar:
        """`rotation_time·|roll|/π`: a roll takes time in proportion to its angle, whatever
        came before (the entry's first roll too).

        Args:
            previous: the control of the segment before (unused).
            control: the `Controls` of the segment about to start (its leaves may be arrays:
                one pause per segment).

        Returns:
            The pause, s.
        """
        return self.rotation_time * jnp.abs(control.roll) / jnp.pi

    def start_segment(self, psi: TissueMap, control: Any, q: State, t: ScalarLike) -> State:
        """The roll: `n_r ← cos φ n_r + sin φ (t_r × n_r)`, then `b_c ← J⁻¹ n_r`.

        Args:
            psi: the tissue map.
            control: the segment's `Controls` (its `roll`, rad).
            q: canonical state at the segment's start.
            t: time, s.

        Returns:
            The state with its bevel rolled.
        """
        p = q[:3]
        columns = _columns(psi, p, t)
        _, t_r, _, n_r = _frame(columns, components(q[3:6]), components(q[6:9]))
        rolled = _add(_scale(jnp.cos(control.roll), n_r), _scale(jnp.sin(control.roll), _cross(t_r, n_r)))
        return jnp.concatenate([p, q[3:6], jnp.stack(_inverse(columns)[0](rolled))])

    def with_pauses(self, controls: Controls, where: Sequence[bool] | None = None) -> Controls:
        """`controls` with a pause of `rotation_time·|roll|/π` before each segment (the roll
        happens at the pause's end, where the segment starts).

        Args:
            controls: the inserting segments.
            where: which segments get a pause (static; default all). A segment that never
                rolls needs none, and a pause of 0 s would still add saved points.

        Returns:
            The segments with their pauses in front: up to twice as many.
        """
        count = controls.duration.shape[0]
        where = [True] * count if where is None else list(where)
        if len(where) != count:
            raise ValueError(f"where has {len(where)} entries for {count} segments")
        pauses = Controls(
            jnp.zeros_like(controls.roll), jnp.zeros_like(controls.spin),
            self.rotation_pause(None, controls), jnp.zeros_like(controls.insert),
            None if controls.duty is None else jnp.zeros_like(controls.duty),
        )  # fmt: skip
        order = [row for i in range(count) for row in ([("pause", i)] if where[i] else []) + [("move", i)]]
        rows = jnp.asarray([i + (0 if kind == "pause" else count) for kind, i in order])
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b])[rows], pauses, controls)

    def trajectory(self, psi: TissueMap, path: Any) -> Any:
        return describe(psi, self, path)


class Trajectory(NamedTuple):
    """A whole 3D rollout, at `m = 1 + segments × saves` saved times.

    Points after an early stop are flagged by `valid = False` and hold the stop state.
    """

    t: Float[Array, " m"]
    """Saved times, s."""
    canonical: Float[Array, "m 9"]
    """Canonical states `(p_c, t_c, b_c)`."""
    real: Float[Array, "m 9"]
    """Real configurations `(p_r, t_r, n_r)`: position (cm), unit tangent, unit bevel
    direction."""
    control: Controls
    """The control of the segment that led to each point (leaves of shape `(m,)`)."""
    valid: Bool[Array, " m"]
    """Whether each point was reached before any early stop."""
    status: Int[Array, ""]
    """A `Status` value."""
    insertion_length: Float[Array, " m"]
    """`L(t)`, cm: the length of the needle body at each saved time, what the driver pushed."""
    canonical_curvature: Float[Array, " m"]
    """Curvature of the canonical tip trace, 1/cm (0 during pauses)."""
    canonical_torsion: Float[Array, " m"]
    """Torsion of the canonical tip trace, 1/cm (0 during pauses and where it is straight)."""
    real_curvature: Float[Array, " m"]
    """Curvature of the real tip trace, 1/cm (0 during pauses)."""
    real_torsion: Float[Array, " m"]
    """Torsion of the real tip trace, 1/cm (0 during pauses and where it is straight)."""
    body: Float[Array, "m 3"]
    """The needle body in real space at the final time: `psi(p_c(τ), t_end)` at saved `τ`."""

    @property
    def position(self) -> Float[Array, "m 3"]:
        """Canonical tip positions, cm."""
        return self.canonical[:, :3]

    @property
    def real_position(self) -> Float[Array, "m 3"]:
        """Real tip positions, cm."""
        return self.real[:, :3]

    @property
    def endpoint(self) -> Endpoint:
        """The final `Endpoint`."""
        return Endpoint(self.t[-1], self.canonical[-1], self.real[-1], self.status)


def curvature_and_torsion(velocity: Any, acceleration: Any, jerk: Any) -> tuple[Any, Any]:
    """`|ṙ×r̈|/|ṙ|³` and `(ṙ×r̈)·r⃛/|ṙ×r̈|²`; 0 where the trace stands still or runs straight
    (curvature below 1e-9/cm), never NaN.

    Args:
        velocity: `ṙ`, cm/s, a 3-vector.
        acceleration: `r̈`, cm/s².
        jerk: `r⃛`, cm/s³.

    Returns:
        `(curvature 1/cm, torsion 1/cm)`.
    """
    cross = jnp.cross(velocity, acceleration)
    speed2 = jnp.sum(velocity * velocity)
    cross2 = jnp.sum(cross * cross)
    moving = speed2 > 0
    bent = cross2 > (1e-9 * speed2**1.5) ** 2
    curvature = jnp.where(
        moving & bent, jnp.sqrt(jnp.where(bent, cross2, 1.0)) / jnp.where(moving, speed2, 1.0) ** 1.5, 0
    )
    torsion = jnp.where(bent, jnp.sum(cross * jerk) / jnp.where(bent, cross2, 1.0), 0.0)
    return curvature, torsion


def _position_jet(psi, needle, control, q, s):
    """`q̇`, and the canonical position's jet `ṗ, p̈, p⃛` along the flow: `p̈` from one jvp of
    the rate (`q̈`), `p⃛` as the second derivative of the position's rate along the flow's
    Taylor polynomial `q + τq̇ + τ²q̈/2`, which needs `J` only: a third derivative of the
    whole rate would differentiate `D²psi` twice more."""
    one = jnp.ones_like(s)

    def field(q_, s_):
        return needle.rate(psi, control, q_, s_)[0]

    qd = field(q, s)
    qdd = jax.jvp(field, (q, s), (qd, one))[1]

    def along(tau):
        return needle.position_rate(psi, control, q + tau * qd + 0.5 * tau * tau * qdd, s + tau)

    def change(tau):
        return jax.jvp(along, (tau,), (one,))[1]

    return qd, (qd[:3], qdd[:3], jax.jvp(change, (jnp.zeros_like(s),), (one,))[1])


def _trace_jet(trace, jet, p, s):
    """Velocity, acceleration and jerk of `trace(p, s)` given the position's jet at `(p, s)`:
    derivatives in one scalar of `trace` along the position's Taylor polynomial."""
    pd, pdd, pddd = jet
    one = jnp.ones_like(s)

    def along(tau):
        return trace(p + tau * pd + tau * tau / 2 * pdd + tau * tau * tau / 6 * pddd, s + tau)

    def derivative(f):
        return lambda tau: jax.jvp(f, (tau,), (one,))[1]

    first = derivative(along)
    second = derivative(first)
    zero = jnp.zeros_like(s)
    return first(zero), second(zero), derivative(second)(zero)


def describe(psi: TissueMap, needle: Needle, path: TipPath) -> Trajectory:
    """The `Trajectory` of a saved 3D rollout.

    Args:
        psi: the 3D tissue map.
        needle: the `Needle` that made `path`.
        path: the rollout's `TipPath`.

    Returns:
        Both spaces, `L(t)`, curvature and torsion of both traces, the final body.
    """
    t, canonical = path.t, path.canonical
    real = jax.vmap(lambda q, s: needle.to_real(psi, q, s))(canonical, t)

    def geometry(control, q, s):
        qd, jet = _position_jet(psi, needle, control, q, s)
        return qd, curvature_and_torsion(*jet), curvature_and_torsion(*_trace_jet(psi, jet, q[:3], s))

    qdot, (k_c, tau_c), (k_r, tau_r) = jax.vmap(geometry)(path.control, canonical, t)
    # During a pause the real tip still moves with the tissue; its trace has no needle
    # curvature to show, so it is masked like the canonical one.
    inserting = path.control.insert != 0

    def masked(values):
        return jnp.where(inserting, values, 0.0)

    # L(t_j) = ∫_{t0}^{t_j} |J(p_c(τ), t_j) ṗ_c(τ)| dτ at every saved t_j: O(m²).
    starts = _piece_starts(psi, needle, path)
    lengths = jax.vmap(lambda at: _length(psi, t, canonical[:, :3], starts, qdot[1:, :3], at))(t)
    body = jax.vmap(lambda p: psi(p, t[-1]))(canonical[:, :3])
    return Trajectory(
        t, canonical, real, path.control, path.valid, path.status, lengths,
        masked(k_c), masked(tau_c), masked(k_r), masked(tau_r), body,
    )  # fmt: skip
