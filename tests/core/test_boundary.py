"""The library never imports the studies: arrows run from experiments/ and benchmarks/ to sb3_wp, never back."""

import ast
from pathlib import Path

import pytest
from setuptools.config.pyprojecttoml import read_configuration

ROOT = Path(__file__).parents[2]
PACKAGE = ROOT / "sb3_wp"
#: the checkout's folders that use the library and are not installed with it
OUTSIDE = ("experiments", "benchmarks")
#: calls whose first argument, a string literal, names a module they import
IMPORTING_CALLS = ("import_module", "__import__")


def imported_modules(source: str, module: str) -> list[str]:
    """
    :param source: a module's code
    :param module: its dotted name (``sb3_wp.envs.wrappers``; a package's is its ``__init__``'s, ``sb3_wp.envs``
        for ``sb3_wp/envs/__init__.py``, with ``.__init__`` kept so that relative imports resolve from it)
    :return: the absolute names of every module it imports: ``import``, ``from ... import`` (relative ones
        resolved) and ``importlib.import_module`` / ``__import__`` of a string literal
    """
    names = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = module.split(".")[: -node.level] if node.level else []
            if node.module:
                names.append(".".join([*base, node.module]))
            else:  # from . import name: a module of the package
                names += [".".join([*base, alias.name]) for alias in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            function = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", None)
            if function in IMPORTING_CALLS and isinstance(node.args[0].value, str):
                names.append(node.args[0].value)
    return names


def outside_imports(root: Path) -> dict[str, list[str]]:
    """:return: module file -> the modules of :data:`OUTSIDE` it imports, for every module of the package at ``root``"""
    found = {}
    for path in sorted(root.rglob("*.py")):
        module = ".".join(path.relative_to(root.parent).with_suffix("").parts)
        names = imported_modules(path.read_text(encoding="utf-8"), module)
        bad = [name for name in names if name.split(".")[0] in OUTSIDE]
        if bad:
            found[str(path.relative_to(root.parent))] = bad
    return found


def test_no_module_of_the_library_imports_the_studies_or_the_benchmarks():
    assert outside_imports(PACKAGE) == {}


@pytest.mark.parametrize(
    "source",
    [
        "import experiments.fig1",
        "import benchmarks",
        "from experiments.reproduce import main",
        "from experiments import swingup",
        "import importlib\nimportlib.import_module('experiments.compare')",
        "from importlib import import_module\nimport_module('benchmarks.demo')",
        "__import__('experiments')",
        "def later():\n    from experiments.stats import mean_std",
    ],
)
def test_every_kind_of_import_of_the_studies_is_caught(tmp_path, source):
    module = tmp_path / "sb3_wp" / "a" / "b" / "module.py"
    module.parent.mkdir(parents=True)
    module.write_text(source)
    (tmp_path / "sb3_wp" / "fine.py").write_text("import sb3_wp.envs\nfrom . import experiments_notes\n")
    assert list(outside_imports(tmp_path / "sb3_wp")) == ["sb3_wp/a/b/module.py"]


def test_the_studies_are_not_installed():
    # The packages pyproject.toml makes setuptools find (and install): the library's, not the checkout's experiments/.
    packages = read_configuration(ROOT / "pyproject.toml")["tool"]["setuptools"]["packages"]
    assert "sb3_wp" in packages and "sb3_wp.envs" in packages
    assert not [name for name in packages if name.split(".")[0] in (*OUTSIDE, "tests")]
