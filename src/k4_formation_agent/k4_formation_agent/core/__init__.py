"""
Pure numerical core of k4_formation: geometry, control laws, model, configuration.

Imports numpy (and PyYAML for file reading) only, never rclpy, so it runs and is tested
without ROS.  See :mod:`.geometry`, :mod:`.laws`, :mod:`.model` and :mod:`.config`.
"""

from .config import ConfigError, FormationConfig, FormationSpec, load_yaml, parse, SimSettings
from .geometry import check_realizable, classical_mds, EDGE_LABELS, EDGES, RealizabilityError
from .laws import agent_control, centralized_velocity, ControlLaw
from .model import euler_stability, euler_step, linearize, simulate, StabilityError

__all__ = [
    'EDGES', 'EDGE_LABELS', 'ConfigError', 'ControlLaw', 'FormationConfig', 'FormationSpec',
    'RealizabilityError', 'SimSettings', 'StabilityError', 'agent_control',
    'centralized_velocity', 'check_realizable', 'classical_mds', 'euler_stability',
    'euler_step', 'linearize', 'load_yaml', 'parse', 'simulate',
]
