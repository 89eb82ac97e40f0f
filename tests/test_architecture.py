"""Package boundaries: no import cycles between marl_viv's modules, the plant knows nothing of the rig, and every
exception type lives in marl_viv.errors.

Every import counts, the ones inside functions too: a lazy import hides a cycle from Python, not from a reader.
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "marl_viv"


def modules() -> dict[str, Path]:
    """{dotted module name: file} of every module of the package."""
    out = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def imports(path: Path, name: str, known: dict) -> set[str]:
    """The package modules that the module ``name`` imports anywhere in its body."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                mod = ".".join(base[:len(base) - node.level + 1] + ([mod] if mod else []))
            subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in known]
            targets = subs if len(subs) == len(node.names) else [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "__import__" and node.args and \
                isinstance(node.args[0], ast.Constant):
            targets = [node.args[0].value]
        for t in targets:
            while t and t not in known:          # 'marl_viv.config.Cfg' -> 'marl_viv.config'
                t = t.rpartition(".")[0]
            if t and t != name and t != "marl_viv":   # the package root only registers the Gymnasium id
                found.add(t)
    return found


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(path, name, known) for name, path in known.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_in_the_package():
    found = cycles(graph())
    assert not found, "import cycles (each line one cycle): " + "; ".join(" <-> ".join(c) for c in found)


def test_the_plant_imports_nothing_of_the_rig():
    bad = {m: sorted(t for t in deps if t.startswith("marl_viv.rig")) for m, deps in graph().items()
           if m.startswith("marl_viv.plant")}
    assert not any(bad.values()), bad


# The package's layers, lowest first: a module imports only from its own folder and from layers below it. The
# ground floor is the top level's shared plumbing; every other top-level module is a thin entry point
# (``python -m marl_viv.NAME``) above all layers, which no layer imports.
LAYERS = ("ground", "plant", "rig", "envs", "algo", "sysid", "classical", "training", "deploy", "experiments")
GROUND = {"marl_viv", "marl_viv.config", "marl_viv.errors", "marl_viv.progress", "marl_viv.run_dir", "marl_viv.cli"}
ENTRY_MAX_LINES = 80


def layer(name: str) -> tuple[int, str]:
    """(rank, folder) of the module ``name``: its layer's index in LAYERS (entry points rank above all)."""
    parts = name.split(".")
    if name in GROUND:
        return 0, "ground"
    if len(parts) == 2 and parts[1] not in LAYERS:               # marl_viv.train, marl_viv.bench, ...
        return len(LAYERS), "entry"
    if parts[1] not in LAYERS:
        raise AssertionError(f"{name}: the folder marl_viv/{parts[1]} is not a layer of LAYERS {LAYERS}")
    return LAYERS.index(parts[1]), parts[1]


def upward_imports(g: dict[str, set[str]]) -> list[str]:
    """The imports of ``g`` that point up the layers or sideways into another folder of the same rank."""
    bad = []
    for mod, deps in sorted(g.items()):
        rank, folder = layer(mod)
        for d in sorted(deps):
            r, f = layer(d)
            if r > rank or (r == rank and f != folder) or (f == "entry" and folder == "entry"):
                bad.append(f"{mod} ({folder}) imports {d} ({f})")
    return bad


def test_the_layer_check_finds_an_upward_import():
    ok = {"marl_viv.envs.core": {"marl_viv.plant.surrogate", "marl_viv.config"},
          "marl_viv.train": {"marl_viv.training.command", "marl_viv.deploy.evaluate"}}
    assert upward_imports(ok) == []
    assert upward_imports({**ok, "marl_viv.plant.surrogate": {"marl_viv.rig.plant"}}) == [
        "marl_viv.plant.surrogate (plant) imports marl_viv.rig.plant (rig)"]
    assert upward_imports({"marl_viv.training.jobs": {"marl_viv.deploy.evaluate"}})          # training -> deploy
    assert upward_imports({"marl_viv.deploy.evaluate": {"marl_viv.evaluate"}})               # a layer -> an entry
    assert upward_imports({"marl_viv.sysid.identify": {"marl_viv.classical.laws"}})          # up, one layer


def test_every_module_imports_only_its_own_layer_and_those_below():
    bad = upward_imports(graph())
    assert not bad, "imports against the layer order " + str(LAYERS) + ":\n" + "\n".join(bad)


def test_package_imports_sit_at_the_top_of_each_module_unless_a_comment_says_why():
    """An import of a marl_viv module inside a function hides a dependency from the reader of the module's head;
    one that must stay there (start-up time, an optional dependency) says why on its line."""
    hidden = []
    for name, path in modules().items():
        lines = path.read_text().splitlines()
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for n in ast.walk(fn):
                mods = ([a.name for a in n.names] if isinstance(n, ast.Import) else
                        [n.module or ""] if isinstance(n, ast.ImportFrom) else [])
                if any(m.startswith("marl_viv") for m in mods) and "#" not in lines[n.lineno - 1]:
                    hidden.append(f"{name}:{n.lineno} in {fn.name}()")
    assert not hidden, hidden


def test_every_entry_point_is_thin():
    long = [f"{name} ({len(path.read_text().splitlines())} lines)" for name, path in modules().items()
            if layer(name)[1] == "entry" and len(path.read_text().splitlines()) > ENTRY_MAX_LINES]
    assert not long, long


def test_train_only_parses_and_dispatches():
    deps = graph()["marl_viv.train"]
    assert not any(d.startswith(("marl_viv.algo", "marl_viv.envs", "marl_viv.plant", "marl_viv.rig.")) for d in deps)


def test_every_exception_type_lives_in_errors():
    stray = []
    for name, path in modules().items():
        if name == "marl_viv.errors":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                    getattr(b, "id", getattr(b, "attr", "")).endswith(("Error", "Exception", "Lost", "Down"))
                    or getattr(b, "id", "") in ("Exception", "BaseException") for b in node.bases):
                stray.append(f"{name}.{node.name}")
    assert not stray, stray


def test_every_documentation_reference_points_at_a_file_of_the_repository():
    import re

    root = PKG.parent
    texts = [p for d in ("marl_viv", "tests", "docs", "rigs", "configs", "curricula") for p in (root / d).rglob("*")
             if p.suffix in (".py", ".md", ".yaml")] + [root / "README.md"]
    missing = []
    for p in texts:
        text = p.read_text()
        assert "../" + "shared" not in text, f"{p} cites the design notes, which a user's clone does not have"
        for ref in re.findall(r"\bdocs/[\w-]+\.md", text):
            if not (root / ref).exists():
                missing.append(f"{p.relative_to(root)}: {ref}")
    assert not missing, missing


def test_every_relative_link_of_the_documentation_resolves():
    import re

    root = PKG.parent
    bad = [(p.name, link) for p in [*(root / "docs").glob("*.md"), root / "README.md"]
           for link in re.findall(r"\]\(([^)#]+)\)", p.read_text())
           if not link.startswith("http") and not (p.parent / link).exists()]
    assert not bad, bad


def test_no_function_is_longer_than_60_lines_but_generated_source():
    generated = {("marl_viv.plant.simd", "_source")}        # the C++ text of the AVX-512 kernel
    long = [f"{name}.{node.name} ({node.end_lineno - node.lineno + 1} lines)" for name, path in modules().items()
            for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60
            and (name, node.name) not in generated]
    assert not long, long


def test_the_manual_is_short_undated_and_its_module_docstrings_brief():
    """docs/ reads in well under an hour (< 8,000 words), README under 15,360 bytes, no dates in the package,
    docs or README, and module docstrings of at most 15 lines (the env pages, which document the spaces, may be
    longer)."""
    import re

    root = PKG.parent
    words = sum(len(p.read_text().split()) for p in (root / "docs").glob("*.md"))
    assert words < 8000, f"docs/ has {words} words"
    assert len((root / "README.md").read_bytes()) < 15360
    date = re.compile(r"20[0-9]{2}-[0-9]{2}-[0-9]{2}")
    dated = [str(p.relative_to(root)) for p in [*(root / "marl_viv").rglob("*.py"), *(root / "docs").glob("*.md"),
                                                root / "README.md"] if date.search(p.read_text())]
    assert not dated, dated
    env_pages = {"marl_viv.envs.core", "marl_viv.envs.pettingzoo_env", "marl_viv.envs.gymnasium_env"}
    long = [f"{name} ({doc.count(chr(10)) + 1} lines)" for name, path in modules().items()
            if name not in env_pages and (doc := ast.get_docstring(ast.parse(path.read_text()), clean=False))
            and doc.count("\n") + 1 > 15]
    assert not long, long


def test_every_test_that_must_run_alone_is_named_as_it_exists():
    """conftest.ALONE_TESTS and ALONE_MODULES keep the real-time rig tests alone on the machine under xdist; a
    renamed test or module would silently lose that (and fail now and then on a busy machine)."""
    import conftest

    tests = PKG.parent / "tests"
    names = {n.name for p in tests.glob("test_*.py") for n in ast.walk(ast.parse(p.read_text()))
             if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}
    assert conftest.ALONE_TESTS <= names, sorted(conftest.ALONE_TESTS - names)
    assert all((tests / f"{m}.py").exists() for m in conftest.ALONE_MODULES)
