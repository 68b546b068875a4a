"""Multi-task depth completion + detection network (thesis §3.3) and its single-task twin."""

from perception.models.config import CONFIGS, NetConfig, get_config
from perception.models.net import DepthDetectNet, build_model

__all__ = ["CONFIGS", "NetConfig", "get_config", "DepthDetectNet", "build_model"]
