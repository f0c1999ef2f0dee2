"""The core install works without any extra, and a command that needs one names it."""

import subprocess
import sys
import tomllib
from pathlib import Path

from gridvision.cli import EXTRA_OF_MODULE, main

ROOT = Path(__file__).resolve().parents[2]

# a Python in which the optional packages cannot be imported, as after `pip install gridvision`
BLOCKED = sorted(EXTRA_OF_MODULE)
BLOCKER = f"""
import importlib.abc, sys
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {BLOCKED!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Blocked())
from gridvision.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _core(*args, cwd):
    return subprocess.run([sys.executable, "-c", BLOCKER, *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def test_every_optional_module_maps_to_an_extra_that_pyproject_declares():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert set(EXTRA_OF_MODULE.values()) <= set(extras)
    core = " ".join(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]).lower()
    for module in ("trimesh", "pyrender", "matplotlib", "pyarrow", "dask", "zmq", "pylsl"):
        assert module not in core, module


def test_render_recover_compare_run_on_the_core_alone(tmp_path):
    traj = tmp_path / "t.csv"
    traj.write_text("t_s,qw,qx,qy,qz\n0,1,0,0,0\n0.1,0.99996,0.00873,0,0\n0.2,0.99985,0.01745,0,0\n")
    r = _core("render", "--trajectory", str(traj), "--out", "ds", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _core(
        "recover", "ds", "--rig", "ds/rig.toml", "--init", "truth", "--out", "p.csv", "--no-progress", cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    r = _core("compare", "p.csv", "ds/truth.csv", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    # what needs an extra says which, in one line, and exits 2
    r = _core(
        "render", "--trajectory", str(traj), "--out", "ds2", "--backend", "pyrender", "--no-progress", cwd=tmp_path
    )
    assert r.returncode == 2 and "the 'render' extra" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = _core("compare", "p.csv", "ds/truth.csv", "--plot", "plots", cwd=tmp_path)
    assert r.returncode == 2 and "the 'plots' extra" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_missing_module_that_no_extra_installs_is_not_hidden(monkeypatch):
    import pytest

    import gridvision.cli.tools as tools

    def broken(args):
        raise ModuleNotFoundError("No module named 'gridvision_typo'", name="gridvision_typo")

    monkeypatch.setattr(tools, "_cmd_warmup", broken)
    with pytest.raises(ModuleNotFoundError):
        main(["warmup"])
