"""Typed, frozen configuration loaded from ``config.toml`` and validated before anything flies.

One module per group of tables (``vehicle``, ``perception``, ``estimation``, ``control``,
``links``, ``mission``, ``sim``), one loader (``loader``: :func:`load_config`); every name is
importable from here. A bad file raises :class:`ConfigError` naming the key, the value and what
is allowed; the CLI turns that into exit code 2.
"""

from uavdrop.config.base import ConfigError, Vec3, spec
from uavdrop.config.consistency import camera_check_failure, consistency, frames_needed
from uavdrop.config.control import ControlConfig, NmpcConfig, PidConfig, ReleaseConfig
from uavdrop.config.estimation import BezierConfig, EstimationConfig, UkfConfig
from uavdrop.config.links import LinksConfig
from uavdrop.config.loader import (
    Config,
    default_config_path,
    describe,
    from_dict,
    load_config,
    merge,
)
from uavdrop.config.mission import LogConfig, MissionConfig, SafetyConfig
from uavdrop.config.perception import CameraConfig, PerceptionConfig, TargetConfig
from uavdrop.config.sim import (
    CampaignConfig,
    SimAutopilotConfig,
    SimCameraConfig,
    SimConfig,
    SimPx4Config,
    SimSitlConfig,
    SimTargetConfig,
    SimWindConfig,
)
from uavdrop.config.vehicle import LoadConfig, TiltLoopConfig, VehicleConfig

__all__ = [
    "BezierConfig",
    "CameraConfig",
    "CampaignConfig",
    "Config",
    "ConfigError",
    "ControlConfig",
    "EstimationConfig",
    "LinksConfig",
    "LoadConfig",
    "LogConfig",
    "MissionConfig",
    "NmpcConfig",
    "PerceptionConfig",
    "PidConfig",
    "ReleaseConfig",
    "SafetyConfig",
    "SimAutopilotConfig",
    "SimCameraConfig",
    "SimConfig",
    "SimPx4Config",
    "SimSitlConfig",
    "SimTargetConfig",
    "SimWindConfig",
    "TargetConfig",
    "TiltLoopConfig",
    "UkfConfig",
    "Vec3",
    "VehicleConfig",
    "camera_check_failure",
    "consistency",
    "default_config_path",
    "describe",
    "frames_needed",
    "from_dict",
    "load_config",
    "merge",
    "spec",
]
