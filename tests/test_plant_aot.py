"""The ahead-of-time compiled plant graphs: built once, loaded after, keyed by what shapes them (plant.aot)."""

from __future__ import annotations

import pytest
import torch

from marl_viv.config import PlantCfg
from marl_viv.errors import MarlVivError
from marl_viv.plant import SurrogatePlant, aot


def affine(x: torch.Tensor, b: torch.Tensor, k: float) -> torch.Tensor:
    """A tiny pure function to package: x * k + b, with the batch in dim 1 of x and dim 0 of b."""
    return x * k + b[None, :]


def data_dependent(x: torch.Tensor) -> torch.Tensor:
    """Not exportable: Python control flow on a tensor value."""
    if float(x.sum()) > 0:
        return x
    return -x


def test_package_is_compiled_once_then_loaded_and_keyed_by_its_constants(tmp_path, monkeypatch):
    monkeypatch.setenv("MARL_VIV_CACHE", str(tmp_path))
    monkeypatch.setattr(aot, "_LOADED", {})
    monkeypatch.setattr(aot, "EVENTS", [])
    ex = (torch.zeros(3, 4), torch.zeros(4))
    fn = aot.load("affine", affine, ex, (1, 0), {"k": 2.0})
    x, b = torch.randn(3, 7), torch.randn(7)            # another batch size than the example's
    assert torch.equal(fn(x, b), affine(x, b, 2.0))
    files = sorted(p.name for p in (tmp_path / "aoti").glob("*.pt2"))
    assert len(files) == 1 and files[0].startswith("affine-")
    aot._LOADED.clear()                                  # as a new process would: from disk
    fn2 = aot.load("affine", affine, ex, (1, 0), {"k": 2.0})
    assert [e[2] for e in aot.EVENTS] == ["compiled", "loaded"]
    assert torch.equal(fn2(x[:, :1], b[:1]), affine(x[:, :1], b[:1], 2.0))   # a batch of one
    aot.load("affine", affine, ex, (1, 0), {"k": 3.0})   # another constant: another package
    assert len(list((tmp_path / "aoti").glob("*.pt2"))) == 2
    assert not list((tmp_path / "aoti").glob("*.tmp.pt2"))


def test_key_changes_with_dtype_and_source():
    cpu = torch.device("cpu")
    k32 = aot.package_key("g", (affine,), {"k": 1.0}, torch.float32, cpu)
    assert k32 != aot.package_key("g", (affine,), {"k": 1.0}, torch.float64, cpu)
    assert k32 != aot.package_key("g", (data_dependent,), {"k": 1.0}, torch.float32, cpu)
    assert k32 == aot.package_key("g", (affine,), {"k": 1.0}, torch.float32, cpu)


def test_failed_compilation_is_a_clear_error_and_leaves_no_package(tmp_path, monkeypatch):
    monkeypatch.setenv("MARL_VIV_CACHE", str(tmp_path))
    monkeypatch.setattr(aot, "_LOADED", {})
    with pytest.raises(MarlVivError) as err:
        aot.load("bad", data_dependent, (torch.ones(3, 4),), (1,), {})
    msg = str(err.value)
    assert "'bad' failed" in msg and "plant.compile=false" in msg and "MARL_VIV_CACHE" in msg
    assert "\n" not in msg
    assert not list((tmp_path / "aoti").glob("*.pt2"))


def test_compiled_plant_matches_eager_over_a_step(plant_cfg):
    """The packaged graph computes the same control step as eager torch (float32, same inputs)."""
    fast = SurrogatePlant(plant_cfg, num_envs=5, seed=3)
    slow = SurrogatePlant(PlantCfg(compile=False), num_envs=5, seed=3)
    slow.x.copy_(fast.x)
    slow.buf = fast.buf.clone()
    slow.head = fast.head
    a = torch.linspace(-1, 1, 10).reshape(5, 2)
    for _ in range(3):
        f, s = fast.step(a), slow.step(a)
    torch.testing.assert_close(fast.x, slow.x, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(f.y_over_d, s.y_over_d, rtol=1e-5, atol=1e-6)


def test_damaged_package_is_rebuilt_and_unwritable_cache_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("MARL_VIV_CACHE", str(tmp_path))
    monkeypatch.setattr(aot, "_LOADED", {})
    monkeypatch.setattr(aot, "EVENTS", [])
    ex = (torch.zeros(3, 4), torch.zeros(4))
    key = aot.package_key("affine", (affine,), {"k": 5.0}, torch.float32, torch.device("cpu"))
    (tmp_path / "aoti").mkdir()
    (tmp_path / "aoti" / f"{key}.pt2").write_bytes(b"not a package")      # e.g. written by a full disk
    fn = aot.load("affine", affine, ex, (1, 0), {"k": 5.0})
    x, b = torch.randn(3, 2), torch.randn(2)
    assert torch.equal(fn(x, b), affine(x, b, 5.0)) and aot.EVENTS[-1][2] == "compiled"
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("MARL_VIV_CACHE", str(blocker))                    # the cache root is a file
    monkeypatch.setattr(aot, "_LOADED", {})
    with pytest.raises(MarlVivError, match=r"cache .*a_file/aoti is not usable.*MARL_VIV_CACHE"):
        aot.load("affine", affine, ex, (1, 0), {"k": 5.0})


def test_gpu_compile_path_traces_whole_and_matches_the_packages_on_cpu():
    """A GPU plant runs dynamics.substeps_chunk and the sensor through ``torch.compile(dynamic=True,
    fullgraph=True)`` (surrogate._jit), not through these packages. No GPU here: the same wrapper on the CPU checks
    what does not depend on the device: the graphs trace whole (no graph break: fullgraph raises), dynamic graphs
    take two batch sizes, and their steps equal the packaged graphs' from the same state.
    Traced with the aot_eager backend: dynamo and AOTAutograd as on a GPU, without inductor's CPU code generation
    (minutes here, and not the Triton code a GPU runs)."""
    import torch._dynamo
    from marl_viv.plant import dynamics as dyn
    from marl_viv.plant import surrogate

    torch._dynamo.utils.counters.clear()
    g = torch.Generator().manual_seed(0)
    for n in (21, 5):
        ref = SurrogatePlant(PlantCfg(kernel="package"), num_envs=n, seed=5)
        jit = SurrogatePlant(PlantCfg(kernel="package"), num_envs=n, seed=5)
        jit._fn = surrogate._jit("chunk", dyn.substeps_chunk, backend="aot_eager")
        jit._sensor_fn = surrogate._jit("sensor", surrogate.sensor_model, backend="aot_eager")
        for _ in range(10):
            a = torch.where(torch.rand(n, 2, generator=g) < 0.5, -1.0, 1.0)
            jit.load_state_dict(ref.state_dict())
            want, got = ref.step(a), jit.step(a)
            torch.testing.assert_close(jit.x, ref.x, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(got.y_over_d, want.y_over_d, rtol=0, atol=1e-6)
            torch.testing.assert_close(got.rpm, want.rpm, rtol=0, atol=1e-3)
    made = torch._dynamo.utils.counters["aot_autograd"]
    assert made["ok"] == made["total"] >= 2 and not torch._dynamo.utils.counters["graph_break"]


def test_a_first_build_says_what_it_builds_and_a_cached_one_is_silent(tmp_path):
    """First start on a machine: one line before (what, why, where cached, how long roughly) and one after; the next
    process loads the package without a word; MARL_VIV_QUIET=1 silences the first one too."""
    import os
    import subprocess
    import sys

    (tmp_path / "probe_mod.py").write_text("def double(x):\n    return x * 2.0 + 1.0\n")
    code = ("import sys, torch; sys.path.insert(0, %r); import probe_mod; from marl_viv.plant import aot; "
            "f = aot.load('probe', probe_mod.double, (torch.zeros(4, 3),), (0,), {}); "
            "print(float(f(torch.ones(2, 3)).sum()))" % str(tmp_path))

    def start(**env):
        full = dict(os.environ, MARL_VIV_CACHE=str(tmp_path / "cache"), OMP_NUM_THREADS="1")
        full.pop("MARL_VIV_QUIET", None)
        full.update(env)
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=full)
    quiet = start(MARL_VIV_QUIET="1", MARL_VIV_CACHE=str(tmp_path / "cache_q"))
    assert quiet.returncode == 0 and "marl_viv:" not in quiet.stderr
    first, second = start(), start()
    assert first.returncode == 0 and first.stdout.strip() == "18.0", first.stderr[-2000:]
    assert "compiling the plant's 'probe' graph ahead of time" in first.stderr and "cached in" in first.stderr
    assert "'probe' graph compiled in" in first.stderr
    assert second.returncode == 0 and "marl_viv:" not in second.stderr
