"""What installing the package asks of a user's environment."""

from pathlib import Path

from packaging.requirements import Requirement
from setuptools.config.pyprojecttoml import read_configuration

PYPROJECT = Path(__file__).parents[1] / "pyproject.toml"


def test_torch_has_a_floor_and_no_ceiling():
    # A library that caps torch would make pip downgrade a user's newer torch; the Makefile pins its own build.
    requirements = [Requirement(text) for text in read_configuration(PYPROJECT)["project"]["dependencies"]]
    (torch,) = [requirement for requirement in requirements if requirement.name == "torch"]
    assert {spec.operator for spec in torch.specifier} == {">="}
    assert torch.specifier.contains("2.15.0") and torch.specifier.contains("3.0.0")
