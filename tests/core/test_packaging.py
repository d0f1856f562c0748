"""What installing the package asks of a user's environment."""

from pathlib import Path

from packaging.requirements import Requirement
from setuptools.config.pyprojecttoml import read_configuration

PYPROJECT = Path(__file__).parents[2] / "pyproject.toml"


def test_torch_has_a_floor_and_no_ceiling():
    # A library that caps torch would make pip downgrade a user's newer torch; the Makefile pins its own build.
    requirements = [Requirement(text) for text in read_configuration(PYPROJECT)["project"]["dependencies"]]
    (torch,) = [requirement for requirement in requirements if requirement.name == "torch"]
    assert {spec.operator for spec in torch.specifier} == {">="}
    assert torch.specifier.contains("2.15.0") and torch.specifier.contains("3.0.0")


def test_the_pages_and_the_code_cite_no_file_outside_the_repository():
    # The science is cited by the paper's equations and sections, never by a section of a document not shipped here.
    root = PYPROJECT.parent
    outside = "SPEC" + " §"
    paths = [root / "README.md", *(root / "docs").glob("*.md")]
    for folder in ("sb3_wp", "tests", "benchmarks"):
        paths += (root / folder).rglob("*.py")
    citing = [str(path.relative_to(root)) for path in paths if outside in path.read_text(encoding="utf-8")]
    assert citing == []
