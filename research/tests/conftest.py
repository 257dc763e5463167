import pytest

# The repository root, the working directory and the bge binary: one definition, tests/python's.
from tests.python.conftest import ROOT, _in_repo_root, bge_bin, run_bge  # noqa: F401


def pytest_collection_modifyitems(items):
    """Every test under research/tests is a research probe's (pytest -m research)."""
    here = ROOT / "research" / "tests"
    for item in items:
        if here in item.path.parents:
            item.add_marker(pytest.mark.research)
