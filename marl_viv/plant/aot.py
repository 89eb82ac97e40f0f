"""Ahead-of-time compiled plant graphs (torch.export + AOTInductor), cached on disk as ``.pt2`` packages.

Why not only ``torch.compile``: its on-disk cache skips inductor's code generation but not dynamo's tracing of the
unrolled substeps, which cost 5-15 s in every new process here (each CLI run, each test subprocess, each study
trial). An AOTInductor package is compiled once per machine (about a minute per graph) and then loads in about
1.5 s, most of it importing inductor (``python -m marl_viv.bench plant --kernel package --json`` prints the
compile or load time as ``aot_packages``). One dynamic-shape graph serves every batch size.

Packages live under ``$MARL_VIV_CACHE`` (default ``~/.cache/marl_viv``, or ``$XDG_CACHE_HOME/marl_viv``), in
``aoti/``, named by a hash of everything that shapes the generated code: the source of the traced functions, the
graph's constants, the dtype and device, torch's version and the CPU's vector ISA. A changed equation therefore
compiles a new package instead of loading a stale one. Concurrent processes (parallel study trials) wait on a file
lock instead of compiling twice.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import inspect
import os
import time
import warnings
from pathlib import Path
from typing import Callable, Sequence

import torch
import torch.utils._pytree as pytree

from marl_viv.errors import MarlVivError
from marl_viv.progress import announce

_LOADED: dict[str, Callable] = {}
# (the key, seconds spent building or loading it, "compiled" or "loaded"), in order: read by the bench
EVENTS: list[tuple[str, float, str]] = []


def cache_dir() -> Path:
    """Where packages are kept: ``$MARL_VIV_CACHE/aoti`` (default ``$XDG_CACHE_HOME/marl_viv/aoti``, where
    XDG_CACHE_HOME defaults to ``~/.cache``)."""
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    root = os.environ.get("MARL_VIV_CACHE") or os.path.join(xdg, "marl_viv")
    return Path(root) / "aoti"


def _isa(device: torch.device) -> str:
    if device.type == "cuda":
        return "cuda-" + "-".join(map(str, torch.cuda.get_device_capability(device)))
    return "cpu-" + torch.backends.cpu.get_cpu_capability()


def package_key(name: str, sources: Sequence[Callable], constants: dict, dtype: torch.dtype,
                device: torch.device) -> str:
    """A file-name-safe key: ``name-<sha256 of sources, constants, dtype, device, torch version, ISA>``.

    ``sources[0]`` is the traced function (its own source); the modules of the others are hashed whole.
    """
    h = hashlib.sha256()
    h.update(inspect.getsource(sources[0]).encode())
    for fn in sources[1:]:
        h.update(inspect.getsource(inspect.getmodule(fn)).encode())   # whole modules: their helpers included
    h.update(repr(sorted(constants.items())).encode())
    h.update(f"{dtype}|{device.type}|{torch.__version__}|{_isa(device)}".encode())
    return f"{name}-{h.hexdigest()[:20]}"


class _Module(torch.nn.Module):
    """Wraps a pure tensor function with Python constants bound, for torch.export."""

    def __init__(self, fn: Callable, constants: dict):
        super().__init__()
        self.fn, self.constants = fn, dict(constants)

    def forward(self, *tensors):
        return self.fn(*tensors, **self.constants)


def _build(name: str, fn: Callable, example: Sequence[torch.Tensor], batch_dims: Sequence[int], constants: dict,
           path: Path) -> None:
    """Export ``fn`` with a dynamic batch size and compile it to the package ``path`` (atomically)."""
    batch = torch.export.Dim("num_envs", min=1, max=1 << 24)
    shapes = tuple({d: batch} for d in batch_dims)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.pt2")
    try:
        with warnings.catch_warnings():   # torch 2.13 warns about its own pytree internals while compiling
            warnings.filterwarnings("ignore", message=r".*LeafSpec.*deprecated", category=FutureWarning)
            ep = torch.export.export(_Module(fn, constants), tuple(example), dynamic_shapes=(shapes,))
            torch._inductor.aoti_compile_and_package(ep, package_path=str(tmp))
        os.replace(tmp, path)
    except Exception as exc:   # not a user mistake: say what failed and how to run without it
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise
        raise MarlVivError(
            f"Ahead-of-time compilation of the plant graph '{name}' failed ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''}). The plant can run without it: set "
            f"plant.compile=false (eager torch, slower). A C++ compiler (gcc) is needed for compilation; "
            f"packages are cached in {cache_dir()} (MARL_VIV_CACHE).") from exc


def _load_built(path: Path):
    """Load a package this machine built (its key holds the CPU's ISA).

    Why the config patch: loading asks inductor for the CPU's vector ISA, which it confirms by compiling and
    dlopen-ing a probe per ISA in subprocesses, 1.7 of the 2.6 s a load took here, in every process. The package
    was compiled here with that ISA, so the probe is redundant; ``cpp.vec_isa_ok=True`` is inductor's documented
    switch to trust the CPU flags without it.
    """
    import torch._inductor.config as inductor_config

    with inductor_config.patch({"cpp.vec_isa_ok": True}):
        return torch._inductor.aoti_load_package(str(path))


@contextlib.contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def load(name: str, fn: Callable, example: Sequence[torch.Tensor], batch_dims: Sequence[int], constants: dict,
         sources: Sequence[Callable] = ()) -> Callable:
    """The AOT-compiled ``fn(*tensors, **constants)``, dynamic in the batch size; built once per machine.

    Args:
        name: short graph name (file prefix).
        fn: pure tensor function; its tensor arguments come first, then keyword ``constants``.
        example: example tensor arguments, with a batch size of at least 2 (a batch of 1 would specialise).
        batch_dims: for each tensor argument, the index of its ``num_envs`` dimension.
        constants: Python values baked into the graph (substep count, dt).
        sources: functions whose whole modules' source is hashed into the key (besides ``fn``'s own source).

    Returns:
        A callable taking tensors shaped like ``example`` (any batch size >= 1; views are copied contiguous) and
        returning ``fn``'s outputs.

    Raises:
        MarlVivError: export or compilation failed, or the cache is not writable (the message says how to run the
            plant eager instead).
    """
    dev = example[0].device
    key = package_key(name, (fn, *sources), constants, example[0].dtype, dev)
    if key in _LOADED:
        return _LOADED[key]
    path = cache_dir() / f"{key}.pt2"
    t0 = time.perf_counter()
    how = "loaded"
    try:
        with _locked(path.with_suffix(".lock")):
            runner = None
            if path.exists():
                try:
                    runner = _load_built(path)
                except Exception:          # a damaged package (e.g. a full disk once): build it again
                    path.unlink()
            if runner is None:
                how = "compiled"
                announce(f"compiling the plant's '{name}' graph ahead of time for this machine, dtype and torch "
                         f"version (once: it is cached in {cache_dir()}; about 15 s to 2 min) ...")
                _build(name, fn, example, batch_dims, constants, path)
                announce(f"'{name}' graph compiled in {time.perf_counter() - t0:.0f} s")
                runner = torch._inductor.aoti_load_package(str(path))
    except OSError as exc:
        raise MarlVivError(f"The compiled-graph cache {cache_dir()} is not usable ({exc.strerror or exc}). Set "
                           f"MARL_VIV_CACHE to a writable directory, or plant.compile=false to run the plant "
                           f"eager (slower).") from None
    EVENTS.append((key, time.perf_counter() - t0, how))

    _LOADED[key] = _flat_call(runner)
    return _LOADED[key]


def _flat_call(runner) -> Callable:
    """A loaded package as a function of its tensors. torch's AOTICompiledModel.__call__ parses the package's call
    spec (two JSON treespecs) and walks pytrees on every call: 0.67 of the 1.9 ms a 64-env control step took on an
    AMD VM (cProfile). The spec is fixed per package, so it is parsed once here and the loader runs the flat inputs
    itself (what __call__ does after its parsing)."""
    loader = runner.loader
    out_spec = pytree.treespec_loads(loader.get_call_spec()[1])

    def call(*tensors):
        # the generated code assumes the row-major strides of the example: a strided view would be read wrongly
        # and silently (a test caught it), so every input is made contiguous (free when it already is)
        return pytree.tree_unflatten(loader.boxed_run([t.contiguous() for t in tensors]), out_spec)
    return call
