"""Where compiled kernels are kept: a per-user folder named for the version and the
kernel sources, or memory when nothing is writable; never a failed run.

CI runs as root, which file modes do not stop, so these tests run the command as an
unprivileged user (setpriv) against an install that user cannot write to: the
checkout itself, owned by root."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from heightmesh import jit
from heightmesh.gridmesh import GridMesh
from heightmesh.readers import read
from helpers import assert_mesh_ok

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "data" / "samples" / "diagonal_hill.pgm"
SETPRIV = shutil.which("setpriv")

needs_setpriv = pytest.mark.skipif(
    os.geteuid() != 0 or SETPRIV is None,
    reason="needs root and setpriv to run the command as an unprivileged user")


def _as_nobody(args, env, cwd):
    """Run heightmesh as user nobody with a minimal environment."""
    cmd = [SETPRIV, "--reuid=65534", "--regid=65534", "--clear-groups",
           sys.executable, "-m", "heightmesh"] + [str(a) for a in args]
    return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=1800)


def _world_writable(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    p.chmod(0o777)
    return p


@pytest.fixture
def shared_tmp():
    """A folder user nobody can reach (pytest's own sit under root's 0700 folder)."""
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="heightmesh-cache-test-"))
    d.chmod(0o777)
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _check_mesh(ply: Path):
    import trimesh

    field = read(str(SAMPLE))
    mesh = trimesh.load(ply, process=False)
    v = np.asarray(mesh.vertices)
    col = np.round(v[:, 0]).astype(int)
    row = (field.shape[0] - 1 - np.round(v[:, 1])).astype(int)
    assert_mesh_ok(GridMesh(np.stack([row, col], 1), np.asarray(mesh.faces)), field,
                   max_error=2.0)


def test_cache_folder_is_named_for_version_and_sources():
    if jit.CACHE_DIR is None:
        pytest.skip("no writable cache folder in this environment")
    assert jit.CACHE_DIR.name == f"heightmesh-{jit.__version__}-{jit.SOURCE_HASH}"
    # every module with kernels, or with numba functions they compile in, is hashed
    for p in sorted((ROOT / "heightmesh").glob("*.py")):
        text = p.read_text()
        if "njit" in text or "from .jit import" in text:
            assert p.stem in jit.KERNEL_MODULES, p.name


@needs_setpriv
def test_read_only_install_compiles_in_memory(shared_tmp):
    # nobody's home does not exist, the checkout is root's: nothing to cache in
    out = _world_writable(shared_tmp / "out")
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": "/nonexistent"}
    p = _as_nobody(["mesh", SAMPLE, "--max-error", "2", "-o", out / "m.ply", "-q"], env, out)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "compiling kernels in memory" in lines[0], p.stderr
    _check_mesh(out / "m.ply")


def test_cache_folder_choice(monkeypatch, tmp_path):
    # NUMBA_CACHE_DIR, else XDG_CACHE_HOME/heightmesh, else ~/.cache/heightmesh; the
    # first writable one (root writes anywhere, so "writable" is simulated here)
    from numba.core import config

    name = f"heightmesh-{jit.__version__}-{jit.SOURCE_HASH}"
    monkeypatch.setattr(config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert jit.find_cache_dir() == tmp_path / "xdg" / "heightmesh" / name
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert jit.find_cache_dir() == tmp_path / "home" / ".cache" / "heightmesh" / name
    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "numba"))
    assert jit.find_cache_dir() == tmp_path / "numba" / name
    monkeypatch.setattr(jit, "_writable", lambda p: False)
    assert jit.find_cache_dir() is None


def test_uncachable_kernel_warns_and_runs(tmp_path):
    """With NUMBA_OPT=0 numba finds dynamic globals in a kernel and will not cache it:
    it warns and the kernel runs (the locator once lacked the file numba names in
    that warning, and the run died of an AttributeError)."""
    code = (
        "import warnings, numpy as np, pywt\n"
        "warnings.simplefilter('always')\n"
        "from heightmesh import dwt\n"
        "x = np.arange(64.0).reshape(8, 8) ** 1.5\n"
        "w = pywt.Wavelet('bior2.2')\n"
        "a, d = dwt.dwt2_level(x, w)\n"
        "b, e = pywt.dwt2(x, w, mode='periodization')\n"
        "assert np.array_equal(a, b) and all(np.array_equal(p, q) for p, q in zip(d, e))\n")
    env = dict(os.environ, NUMBA_OPT="0", NUMBA_CACHE_DIR=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "Cannot cache compiled function" in r.stderr
