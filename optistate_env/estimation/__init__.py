"""State estimation: leg odometry, the OptiState Kalman filter, baselines, noise fitting.

Every estimator consumes sensor readings, the MPC's forces, the gait's reference contact and the
robot model, never simulator internals (DESIGN §2, §6).
"""

from optistate_env.conventions import STATE_NAMES
from optistate_env.estimation.base import Estimator, ScreeningConfig
from optistate_env.estimation.kf_batch import BatchKF
from optistate_env.estimation.linear_kf import LinearKF, LinearKFConfig
from optistate_env.estimation.noise import NoiseModel, load_noise
from optistate_env.estimation.odometry import LegOdometry, OdometryReading
from optistate_env.estimation.optistate_kf import MEAS_NAMES, KFConfig, OptiStateKF
from optistate_env.estimation.recording import RECORDING_COLUMNS, Recording, replay

__all__ = [
    "MEAS_NAMES",
    "RECORDING_COLUMNS",
    "STATE_NAMES",
    "BatchKF",
    "Estimator",
    "KFConfig",
    "LegOdometry",
    "LinearKF",
    "LinearKFConfig",
    "NoiseModel",
    "OdometryReading",
    "OptiStateKF",
    "Recording",
    "ScreeningConfig",
    "load_noise",
    "replay",
]
