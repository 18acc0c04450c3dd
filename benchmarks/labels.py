"""A CT-sized label image read as a workspace: the memory and time of `label_workspace`.

The image is 512 × 512 × 300 voxels of uint8 (0.7 × 0.7 × 1.0 mm, 75 MiB on disk as an
uncompressed MetaImage `.mha`), with a ball for the target and a slab and a tube for the
obstacles. A workspace over a 10 × 10 × 10 cm box of it reads only the voxels over the box,
its 1 cm margin and 12 voxels of padding, streamed from the file. Each load runs in a fresh
process, so that its peak resident memory (Linux's `VmHWM`) is its own; the baseline is a
process that only imports needlejax and SimpleITK. The whole image as one float64 array is
600 MiB; its distance transforms would hold several such arrays.

    python benchmarks/labels.py
    python benchmarks/labels.py --box 16     # a 16 cm box
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

SIZE = (512, 512, 300)  # voxels, (x, y, z)
SPACING = (0.7, 0.7, 1.0)  # mm

CHILD = """
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import SimpleITK
import needlejax as nj
path, box = sys.argv[1], float(sys.argv[2])
seconds = None
if box > 0:
    lower = [6.0, 6.0, 8.0]
    start = time.perf_counter()
    space = nj.label_workspace(path, obstacles=[1, 2], target=3, bounds=lower + [c + box for c in lower])
    space.obstacles.lipschitz.block_until_ready()
    seconds = time.perf_counter() - start
    shape = space.obstacles.spline.coefficients.shape
else:
    shape = None
# VmHWM: this process's own peak (ru_maxrss would carry the parent's over the fork)
peak = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM")) / 1024
print(json.dumps({"peak_mib": peak, "seconds": seconds, "coefficients": shape}))
"""


def write_image(path: Path) -> None:
    """The CT-sized label image: a ball (3), a slab (1) and a tube (2), in mm."""
    import SimpleITK as sitk

    labels = np.zeros(SIZE[::-1], np.uint8)  # (z, y, x), as SimpleITK's arrays are
    z, y, x = np.ogrid[: SIZE[2], : SIZE[1], : SIZE[0]]
    x, y, z = x * SPACING[0], y * SPACING[1], z * SPACING[2]
    for value, shape in [
        (1, (np.abs(y - 130.0) < 8.0) & (z > 60.0)),
        (2, (x - 90.0) ** 2 + (z - 130.0) ** 2 < 25.0),
        (3, (x - 110.0) ** 2 + (y - 110.0) ** 2 + (z - 130.0) ** 2 < 100.0),
    ]:
        labels[np.broadcast_to(shape, labels.shape)] = value
    image = sitk.GetImageFromArray(labels)
    image.SetSpacing(SPACING)
    sitk.WriteImage(image, str(path), useCompression=False)


def measure(path: Path, box: float) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), str(box)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--box", type=float, default=10.0, help="the bounds' side, cm")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ct_labels.mha"
        write_image(path)
        print(f"image {SIZE[0]} x {SIZE[1]} x {SIZE[2]} voxels, {path.stat().st_size / 2**20:.0f} MiB on disk")
        baseline = measure(path, 0.0)
        loaded = measure(path, args.box)
    print(f"imports alone: peak {baseline['peak_mib']:.0f} MiB")
    print(
        f"label_workspace over a {args.box:g} cm box: peak {loaded['peak_mib']:.0f} MiB "
        f"(+{loaded['peak_mib'] - baseline['peak_mib']:.0f} MiB), {loaded['seconds']:.2f} s, "
        f"coefficients {tuple(loaded['coefficients'])}"
    )
    whole = np.prod(SIZE) * 8 / 2**20
    print(f"the whole image as one float64 array: {whole:.0f} MiB")


if __name__ == "__main__":
    main()
