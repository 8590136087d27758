import dataclasses

import pytest

from hilbridge.config import load_config
from hilbridge.model import build_robot


@pytest.fixture(scope="session")
def cfg2():
    return load_config("configs/lwr2.yaml")


@pytest.fixture(scope="session")
def cfg7():
    return load_config("configs/lwr7.yaml")


@pytest.fixture(scope="session")
def robot2(cfg2):
    return build_robot(cfg2)


@pytest.fixture(scope="session")
def robot7(cfg7):
    return build_robot(cfg7)


def ideal_sensors(cfg):
    """No quantisation, no noise."""
    s = dataclasses.replace(cfg.sensors, link_encoder_resolution_rad=0.0, motor_encoder_resolution_rad=0.0,
                            torque_resolution_nm=0.0, torque_noise_nm=0.0)
    return dataclasses.replace(cfg, sensors=s)
