"""`import vtjax` itself: what it prints, and the import graph of the library and the scripts."""

import ast
import pathlib
import subprocess
import sys

import pytest


def test_import_prints_nothing_on_stdout():
    # mujoco-mjx prints "Failed to import warp: ..." on stdout when Warp is absent (as here);
    # vtjax swallows exactly that notice. Checked in a fresh interpreter, where mjx is new.
    out = subprocess.run([sys.executable, "-c", "import vtjax; import mujoco.mjx; print('ok')"],
                         capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout == "ok\n", out.stdout
    plain = subprocess.run([sys.executable, "-c", "from mujoco import mjx"], capture_output=True, text=True,
                           check=True, timeout=300)
    # The check above can fail: without vtjax the notice does appear (when Warp is not installed).
    try:
        import warp  # noqa: F401
    except ImportError:
        assert "Failed to import warp" in plain.stdout


# ---------------------------------------------------------------------- the import graph
ROOT = pathlib.Path(__file__).resolve().parents[1]


def _modules(folder: str) -> dict:
    """{dotted name: path} of the .py files under ROOT/folder."""
    out = {}
    for p in sorted((ROOT / folder).rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports(path: pathlib.Path, top_level_only: bool):
    """(module, name) of each absolute import in `path` (name None for `import x`); with
    `top_level_only`, only those that run on import (not in functions, not TYPE_CHECKING)."""
    tree = ast.parse(path.read_text())
    if top_level_only:
        nodes = []
        for node in tree.body:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            nodes.extend(ast.walk(node) if isinstance(node, (ast.If, ast.Try)) else [node])
    else:
        nodes = list(ast.walk(tree))
    for n in nodes:
        if isinstance(n, ast.Import):
            yield from ((a.name, None) for a in n.names)
        elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
            yield from ((n.module, a.name) for a in n.names)


@pytest.mark.parametrize("top_level_only", [True, False], ids=["on import", "also inside functions"])
def test_the_library_has_no_import_cycles(top_level_only):
    mods = _modules("vtjax")
    graph = {}
    for m, path in mods.items():
        targets = {f"{mod}.{name}" if name and f"{mod}.{name}" in mods else mod
                   for mod, name in _imports(path, top_level_only=top_level_only)}
        # A submodule importing its own package (`import vtjax` in vtjax.train) is no cycle.
        graph[m] = {t for t in targets if t in mods and t != m and not m.startswith(t + ".")}
    assert graph["vtjax.envs.base"] >= {"vtjax.envs.dr", "vtjax.render"}  # the graph is read, not empty
    done, cycles = set(), []

    def visit(m, stack):
        for t in sorted(graph[m]):
            if t in stack:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in done:
                visit(t, stack + [t])
        done.add(m)
    for m in sorted(graph):
        if m not in done:
            visit(m, [m])
    assert not cycles, cycles


def test_the_library_imports_no_script_and_no_script_imports_another():
    experiments = {p.stem: p for p in [*(ROOT / "experiments").glob("*.py"), *(ROOT / "experiments" / "tools").glob("*.py")]}
    scripts = {name for name, p in experiments.items() if "__main__" in p.read_text()}
    assert {"run", "evaluate", "table1", "plots"} <= scripts
    for path in _modules("vtjax").values():
        names = {mod.split(".")[0] for mod, _ in _imports(path, top_level_only=False)}
        assert not names & set(experiments), (path, names & set(experiments))
    for name in scripts:
        imported = {mod.split(".")[0] for mod, _ in _imports(experiments[name], top_level_only=False)}
        assert not imported & (scripts - {name}), (name, imported & scripts)


def test_experiments_top_level_holds_the_user_scripts_and_tools_the_rest():
    top = {p.stem for p in (ROOT / "experiments").glob("*.py")}
    assert top == {"run", "evaluate", "table1", "plots", "quickstart"}, top
    readme = (ROOT / "experiments" / "README.md").read_text()
    for p in [*(ROOT / "experiments").glob("*.py"), *(ROOT / "experiments" / "tools").glob("*.py")]:
        assert p.name in readme, f"experiments/README.md does not mention {p.name}"


def test_no_module_edits_sys_path():
    # The scripts import the installed library and their own folder's modules; none adds to sys.path.
    for path in [*(ROOT / "experiments").rglob("*.py"), *_modules("vtjax").values()]:
        calls = [ast.unparse(n.func) for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Call)]
        assert not [c for c in calls if c.startswith("sys.path.")], path


CORE = ("config", "train", "sharding", "distill", "envs", "render", "agents")  # the pure-functional core
HARNESS = ("runs", "cli", "gym", "playground")  # the run harness, the scripts' helpers and the adapters


def test_the_core_never_imports_the_run_harness_or_the_adapters():
    mods = _modules("vtjax")
    assert set(CORE) | set(HARNESS) <= {m.split(".")[1] for m in mods if "." in m}  # every name is a module
    for m, path in mods.items():
        if "." not in m or m.split(".")[1] not in CORE:
            continue
        for mod, name in _imports(path, top_level_only=False):
            target = f"{mod}.{name}" if name else mod
            assert not any(target == f"vtjax.{h}" or target.startswith(f"vtjax.{h}.") or mod == f"vtjax.{h}"
                           for h in HARNESS), (m, target)


def test_each_public_name_has_one_home_and_is_imported_from_it():
    """A module's __all__ lists what it defines (or its subpackages do), and the library, the
    scripts and the tests import each vtjax class and function from that home."""
    import importlib
    import inspect

    def home_of(obj):
        return getattr(obj, "__module__", "") if inspect.isclass(obj) or inspect.isfunction(obj) else None

    checked = 0
    for m in _modules("vtjax"):
        mod = importlib.import_module(m)
        for name in getattr(mod, "__all__", ()):
            home = home_of(getattr(mod, name))
            if home and home.startswith("vtjax"):  # vtjax.playground.State is mujoco_playground's own
                assert home == m or home.startswith(m + "."), f"{m}.__all__ lists {name}, whose home is {home}"
                checked += 1
    assert checked > 100
    files = [*(ROOT / "vtjax").rglob("*.py"), *(ROOT / "experiments").rglob("*.py"), *(ROOT / "tests").rglob("*.py")]
    for path in files:
        for mod_name, name in _imports(path, top_level_only=False):
            if not mod_name.startswith("vtjax") or name is None:
                continue
            mod = importlib.import_module(mod_name)
            home = home_of(getattr(mod, name, None))
            if home and home.startswith("vtjax") and home != mod_name:
                assert home.startswith(mod_name + ".") and name in getattr(mod, "__all__", ()), \
                    f"{path.relative_to(ROOT)} imports {name} from {mod_name}; its home is {home}"


def test_the_library_raises_its_own_error_not_the_scripts():
    # vtjax.cli is the scripts' helpers: its UsageError is for their flags, RunError the library's.
    for m, path in _modules("vtjax").items():
        if m in ("vtjax.cli", "vtjax.runs.errors"):
            continue
        names = {name for mod, name in _imports(path, top_level_only=False) if mod == "vtjax.cli"}
        assert "UsageError" not in names and "Parser" not in names, (m, names)
