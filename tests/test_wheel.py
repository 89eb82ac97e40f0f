"""A built wheel carries the shipped configs, curricula and rigs, installs without the clone, and trains from any
directory (a non-editable ``pip install .`` works)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(900)
def test_the_wheel_installs_and_trains_from_another_directory(tmp_path):
    src = tmp_path / "src"
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for f in files:                       # the tracked tree only: a build leaves nothing in the clone
        if (ROOT / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-q",
                          "-w", str(tmp_path / "dist")], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("marl_viv-*.whl")
    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    for shipped in ("configs", "curricula", "rigs"):
        want = {f"marl_viv/_data/{f}" for f in files if f.startswith(f"{shipped}/") and f.endswith((".yaml", ".json"))}
        assert want and want <= set(names), (shipped, sorted(want - set(names)))
    # every package of the source tree is in the wheel (a new subpackage missing from pyproject.toml fails here)
    pkgs = {str(Path(f).parent) for f in files if f.startswith("marl_viv/") and f.endswith("__init__.py")}
    assert {p for p in pkgs if not any(n.startswith(p + "/") for n in names)} == set()
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    res = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OMP_NUM_THREADS": "1"}

    def run(*args):
        return subprocess.run([str(py), *args], capture_output=True, text=True, timeout=600, cwd=elsewhere, env=env)
    res = run("-c", "import marl_viv, marl_viv.config as c, marl_viv.training.curriculum as k; "
                    "print(marl_viv.__file__); print(c.CONFIG_DIR); print(k.CURRICULA_DIR); print(c.RIG_DIR)")
    assert res.returncode == 0, res.stderr[-2000:]
    paths = res.stdout.split()
    assert all(str(venv) in p for p in paths), paths          # the wheel's files, not the clone's
    res = run("-m", "marl_viv.train", "--help")
    assert res.returncode == 0 and "usage" in res.stdout, res.stderr[-2000:]
    res = run("-c", "from marl_viv import config; from marl_viv.training import curriculum; "
                    "curriculum.load('staggered_2stage'); config.load_rig_config('twin_stiff'); "
                    "config.law_path('staggered_2stage').read_text()")
    assert res.returncode == 0, res.stderr[-2000:]
    res = run("-m", "marl_viv.train", "--config", "underactuated_staggered", "--algo", "ppo", "--run-dir",
              str(tmp_path / "r"), "env.num_envs=4", "train.num_steps_per_env=16", "train.hidden=[16,16]",
              "train.iterations=1", "--no-eval")
    assert res.returncode == 0, res.stdout[-1500:] + res.stderr[-2000:]
    assert (tmp_path / "r" / "checkpoints" / "ckpt-1.pt").exists()
