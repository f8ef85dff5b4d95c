import pytest

from rig.model import RigModel, default_params


@pytest.fixture(scope="session")
def params():
    return default_params()


@pytest.fixture(scope="session")
def model_up(params):
    """Wind-tunnel mounting (wing up)."""
    return RigModel(params.with_changes({"mounting": "wing_up"}))


@pytest.fixture(scope="session")
def model_down(params):
    """Identification mounting (upside down)."""
    return RigModel(params.with_changes({"mounting": "upside_down"}))
