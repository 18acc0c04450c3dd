import subprocess
import sys

import needlejax as nj


def test_import_changes_no_global_configuration():
    code = (
        "import jax, matplotlib; x64, backend = jax.config.jax_enable_x64, matplotlib.get_backend()\n"
        "import needlejax, needlejax.plotting\n"
        "assert (jax.config.jax_enable_x64, matplotlib.get_backend()) == (x64, backend)\n"
        "print(x64)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_every_public_name_is_documented():
    public = [name for name in dir(nj) if not name.startswith("_") and callable(getattr(nj, name))]
    assert len(public) > 20
    undocumented = [name for name in public if not (getattr(nj, name).__doc__ or "").strip()]
    assert undocumented == []
    assert nj.__version__
