"""Batches in fixed blocks, sharded over devices with `jax.sharding` (`Mesh`, `NamedSharding`).

XLA's results on CPU depend on an array's length at the 1e-14 level: the same `vmap` over
1,001 rows and over 1,004 padded rows differs in some rows (the vectorised loop's tail). So
every batch here is padded to whole blocks of `BLOCK` rows on every device, `BLOCK × devices`
rows at a time; each device runs the vmapped function over its whole blocks, with no tail,
and the padding is cut off again. A row's result is then the same, bit for bit, on one
device or on many (tested). Each device vmaps over all its rows at once rather than mapping
block by block: a `lax.map` over blocks runs 1.5× slower on a 2-core CPU, which then no
longer splits each operation between its cores.

After `jax.distributed.initialize`, the mesh spans every process's devices: each process
builds the same batch, feeds its own devices their blocks, and gathers every row back.
"""

from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

BLOCK = 1024
"""Rows per block: one compiled `vmap` of this many rows, the unit of every batch."""


def device_mesh(devices: int | None = None) -> Mesh:
    """A one-axis mesh (`"batch"`) over the first `devices` devices (default: all, in every
    process: after `jax.distributed.initialize`, the global devices).

    Args:
        devices: how many; at most `len(jax.devices())`.

    Returns:
        The `Mesh`.

    Raises:
        ValueError: for more devices than there are, or fewer than 1.
    """
    available = jax.devices()
    count = len(available) if devices is None else devices
    if not 1 <= count <= len(available):
        raise ValueError(f"{count} devices asked for, {len(available)} available ({available[0].platform})")
    if jax.process_count() > 1 and count != len(available):
        raise ValueError(
            f"with {jax.process_count()} processes a sweep runs on all {len(available)} devices, not {count}"
        )
    return Mesh(np.asarray(available[:count]), ("batch",))


def padded_rows(n: int, block: int, devices: int) -> int:
    """`n` rounded up to a multiple of `block × devices` (at least one block per device).

    Args:
        n: rows.
        block: rows per block.
        devices: devices the blocks are sharded over.

    Returns:
        The padded row count.
    """
    unit = block * devices
    return max(unit, -(-n // unit) * unit)


class Blocked:
    """`function` of one row, run over a batch in blocks of `block` rows, the blocks sharded
    over `mesh`'s devices: `Blocked(function, mesh)(batch)`.

    Args:
        function: `function(row) -> pytree of arrays`; `row` is a pytree of arrays (one row
            of each leaf).
        mesh: a one-axis mesh named `"batch"` (`device_mesh`); default one device.
        block: rows per block.
        per_device: run each device's blocks apart, in a `shard_map` (for a function that
            batches as a loop over its rows, as the planner does on a CPU).
    """

    def __init__(self, function: Callable, mesh: Mesh | None = None, *, block: int = BLOCK, per_device: bool = False):
        self.mesh = device_mesh(1) if mesh is None else mesh
        """The devices."""
        self.block = block
        """Rows per block."""
        self.sharding = sharding = NamedSharding(self.mesh, P("batch"))
        # jit with the batch axis sharded: XLA's partitioner gives each device its whole
        # blocks (the rows are independent, so it needs no communication but the loops'
        # shared trip counts). It cannot split a loop over rows, which the planner's
        # batching rule makes of a CPU's rows (`rrt._in_turn`): with `per_device`, each
        # device runs its own blocks in a `shard_map`. Not for everything: diffrax's closure
        # conversion rejects the per-device array types inside one (`check_vma=False` is
        # for a `lax.cond`'s skipped branch, whose zeros are typed as on every device).
        blocks = jax.vmap(jax.vmap(function))
        if per_device:
            blocks = jax.shard_map(blocks, mesh=self.mesh, in_specs=P("batch"), out_specs=P("batch"), check_vma=False)
        self.compiled_function = jax.jit(blocks, in_shardings=sharding, out_shardings=sharding)
        """The jitted function of the blocks (`prepare`'s output): `.lower(blocks).compile()`
        compiles it ahead of a call."""

    def prepare(self, batch: Any) -> Any:
        """`batch` padded to whole blocks on every device; the padding repeats the last row
        (valid inputs, whose results `finish` cuts off).

        Args:
            batch: a pytree whose leaves have a leading axis of `n` rows.

        Returns:
            The same pytree of `(blocks, block, ...)` arrays.
        """
        n = jax.tree.leaves(batch)[0].shape[0]
        total = padded_rows(n, self.block, self.mesh.devices.size)

        def blocks(leaf):
            leaf = np.asarray(leaf)
            padding = np.repeat(leaf[-1:], total - n, axis=0)
            leaf = np.concatenate([leaf, padding]).reshape(total // self.block, self.block, *leaf.shape[1:])
            if jax.process_count() == 1:
                return leaf
            # Several processes (`jax.distributed`): each holds the whole batch and hands its
            # own devices their blocks of one global array.
            return jax.make_array_from_callback(leaf.shape, self.sharding, lambda index: leaf[index])

        return jax.tree.map(blocks, batch)

    def finish(self, out: Any, n: int) -> Any:
        """The first `n` rows of a blocked result (views of the fetched result: slicing on
        the device would copy it once more). With several processes, every process gathers
        every row.

        Args:
            out: the compiled function's result, `(blocks, block, ...)` leaves.
            n: the rows before padding.

        Returns:
            The result as `(n, ...)` NumPy arrays.
        """
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            out = multihost_utils.process_allgather(out, tiled=True)
        return jax.tree.map(lambda leaf: np.asarray(leaf).reshape(-1, *leaf.shape[2:])[:n], out)

    def __call__(self, batch: Any) -> Any:
        """The function over every row of `batch`: the same results, bit for bit, on any
        device count; the same `n` again compiles nothing.

        Args:
            batch: a pytree whose leaves have a leading axis of `n` rows.

        Returns:
            The results, `(n, ...)` NumPy arrays.
        """
        n = jax.tree.leaves(batch)[0].shape[0]
        return self.finish(self.compiled_function(self.prepare(batch)), n)
