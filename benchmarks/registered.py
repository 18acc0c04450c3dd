"""Rollouts through a registered map against the same rollouts through `Breathing`.

The case is `rollout.py`'s 3D one (κ = 0.0468 1/cm, v = 1 cm/s, 8 s spinning at 0.3 rad/s,
RK4 with 64 steps, float64, N entry directions from (-8, 0, 0)). The registered map has 8
phases over `Breathing`'s 4 s breath, each a cubic B-spline on an 8 × 8 × 8 mesh (ITK's
11 × 11 × 11 control grid) over [-12, 4] × [-10, 10] × [-10, 10] cm, its coefficients
`Breathing`'s displacement at the nodes: the shape of what SimpleITK's B-spline registration
writes. Both maps run through the same `simulate_endpoint`; each ratio is the median over
interleaved rounds (`rollout.interleaved`). Target: registered ≤ 10× `Breathing`.

    python benchmarks/registered.py                 # N = 10,000
    python benchmarks/registered.py --sizes 1000 10000 --rounds 5
"""

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import rollout  # noqa: E402

import needlejax as nj  # noqa: E402

PHASES, MESH = 8, 8
DOMAIN = np.array([[-12.0, 4.0], [-10.0, 10.0], [-10.0, 10.0]])  # cm


def breathing_registered(breathing: nj.Breathing) -> nj.RegisteredMap:
    """`breathing` sampled as K registered phases on an ITK-shaped B-spline grid."""
    spacing = (DOMAIN[:, 1] - DOMAIN[:, 0]) / MESH
    origin = DOMAIN[:, 0] - spacing  # ITK's grid starts one node before the domain
    axes = [origin[a] + spacing[a] * np.arange(MESH + 3) for a in range(3)]
    nodes = jnp.asarray(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1))
    period = 2 * np.pi / float(breathing.omega)
    times = np.arange(PHASES) * period / PHASES
    field = jax.vmap(jax.vmap(jax.vmap(lambda p, t: breathing(p, t) - p, (0, None)), (0, None)), (0, None))
    chains = [
        (nj.images.SplineField(field(nodes, t)[None], jnp.asarray(origin), jnp.diag(1.0 / spacing),
                                 (1.0,) * 3, (MESH + 1.0,) * 3),)
        for t in times
    ]  # fmt: skip
    return nj.RegisteredMap.from_phases(chains, nj.images.phase_spline(times, period))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000])
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()

    breathing, needle, ctrl = rollout._spatial_problem()
    registered = breathing_registered(breathing)
    solver = nj.FixedStep(steps=args.steps)

    def run(psi):
        return jax.jit(
            lambda elevations: (
                jax.vmap(lambda q: nj.simulate_endpoint(psi, needle, ctrl, q, solver=solver))(
                    rollout.breathing_entries(elevations)
                ).real
            )
        )

    rows = {"Breathing": run(breathing), "registered": run(registered)}
    print(f"3D rollouts, RK4 {args.steps} steps: {PHASES} phases on a {MESH}³ mesh against Breathing")
    print(
        f"{'N':>7} | {'Breathing /s':>12} | {'registered /s':>13} | {'ratio':>6} | {'compile s':>9} | {'end gap cm':>10}"
    )
    for n in args.sizes:
        elevations = jnp.linspace(-1.0, 1.0, n)
        start = time.perf_counter()
        ends = np.asarray(rows["registered"](elevations))
        compile_s = time.perf_counter() - start
        best, ratio = rollout.interleaved(rows, elevations, args.rounds)
        gap = float(np.max(np.linalg.norm(ends - np.asarray(rows["Breathing"](elevations)), axis=1)))
        print(
            f"{n:>7,} | {n / best['Breathing']:>12,.0f} | {n / best['registered']:>13,.0f} | "
            f"{ratio['registered']:>5.2f}x | {compile_s:>9.2f} | {gap:>10.1e}"
        )
    print("ratio: registered over Breathing, median of interleaved rounds (target <= 10);")
    print("end gap: the real end points' largest distance (the B-spline only samples Breathing)")


if __name__ == "__main__":
    main()
