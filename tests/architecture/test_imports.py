"""The import stack: each layer imports only those below it, with no cycles.

Layers, from the bottom: ``epose.core`` (no TensorFlow), ``efficientpose``
(the Keras model), ``generators`` (data), ``eval`` (evaluation) and
``epose.apps`` (training, inference, export, the CLIs). docs/ARCHITECTURE.md
explains the stack; ``.importlinter`` states it as contracts.
"""

import ast
import pathlib
import subprocess
import sys

import grimp
import pytest
from importlinter.cli import lint_imports

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGES = ("epose", "efficientpose", "generators", "eval")
# Below the applications, no module may import the project's own code inside
# a function; the applications may, so that `-h` answers without loading Keras.
BELOW_APPLICATIONS = ("epose/core", "efficientpose", "generators", "eval")
# Modules that must load without TensorFlow: the dataset readers and metrics
# that a user without a GPU stack (or a devkit script) imports on their own.
TENSORFLOW_FREE = ("generators.linemod", "generators.occlusion", "generators.kitti", "generators.nuscenes",
                   "generators.bop", "generators.registry", "eval.metrics", "eval.matching", "eval.aggregate",
                   "eval.kitti", "eval.nuscenes_submission", "eval.bop_results",
                   "epose.core.geometry", "epose.core.drawing",
                   # train.py checks its command line before it imports TensorFlow.
                   "epose.apps.training.cli", "epose.apps.training.resume", "epose.apps.training.entry",
                   # A long benchmark checks its options (and answers -h) before it loads Keras.
                   "benchmarks.bench_learning", "benchmarks.bench_probe",
                   # The package's public names load on first use; the export checks its options first.
                   "efficientpose", "efficientpose.export")


@pytest.fixture(scope="module")
def graph():
    sys.path.insert(0, str(ROOT))
    try:
        return grimp.build_graph(*PACKAGES, include_external_packages=False)
    finally:
        sys.path.remove(str(ROOT))


def test_import_linter_contracts_are_kept(monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.syspath_prepend(str(ROOT))
    assert lint_imports(config_filename=str(ROOT / ".importlinter")) == 0, "run `lint-imports` to see the broken contract"


def _strongly_connected(graph):
    """Tarjan's strongly connected components of the module graph (iterative)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []
    for start in sorted(graph.modules):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.find_modules_directly_imported_by(start))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = set()
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.add(member)
                        if member == node:
                            break
                    components.append(component)
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return components


def test_no_cycles_between_files(graph):
    cycles = [sorted(c) for c in _strongly_connected(graph) if len(c) > 1]
    assert cycles == [], f"files that import each other: {cycles}"


def test_cycle_finder_finds_a_planted_cycle(graph):
    graph.add_import(importer="epose.core.config", imported="epose.core.naming")
    graph.add_import(importer="epose.core.naming", imported="epose.core.config")
    cycles = [c for c in _strongly_connected(graph) if len(c) > 1]
    assert {"epose.core.config", "epose.core.naming"} in cycles
    graph.remove_import(importer="epose.core.naming", imported="epose.core.config")


def _late_project_imports(path):
    """(line, module) of imports of project packages inside function bodies of ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for function in ast.walk(tree):
        if not isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        if function.name == "__getattr__" and path.name == "__init__.py":
            # A package's lazy attribute (PEP 562) re-exports one of its own
            # submodules that needs Keras, so that importing the package does not.
            continue
        for node in ast.walk(function):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            found += [(node.lineno, name) for name in names if name.split(".")[0] in PACKAGES]
    return found


def test_no_function_local_imports_of_project_code_below_applications():
    offenders = []
    for folder in BELOW_APPLICATIONS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            offenders += [f"{path.relative_to(ROOT)}:{line} imports {name}" for line, name in _late_project_imports(path)]
    assert offenders == [], "import these at the top of the module:\n" + "\n".join(offenders)


def test_late_import_finder_sees_an_import_in_a_function(tmp_path):
    source = tmp_path / "module.py"
    source.write_text("import numpy\n\ndef f():\n    from eval.metrics import add\n    import numpy\n    return add\n")
    assert _late_project_imports(source) == [(4, "eval.metrics")]


@pytest.mark.parametrize("module", TENSORFLOW_FREE)
def test_module_loads_without_tensorflow(module):
    code = f"import sys, {module}; print(sorted(m for m in ('tensorflow', 'keras') if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]", f"importing {module} loaded {result.stdout.strip()}"
