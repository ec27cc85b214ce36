"""Pure numerical core of k4_formation: geometry, control laws, model, configuration.

Imports numpy (and PyYAML for file reading) only, never rclpy, so it runs and is tested
without ROS.  See :mod:`.geometry`, :mod:`.laws`, :mod:`.model` and :mod:`.config`.
"""

from .config import ConfigError, FormationConfig, FormationSpec, SimSettings, load_yaml, parse
from .geometry import EDGE_LABELS, EDGES, RealizabilityError, check_realizable, classical_mds
from .laws import ControlLaw, agent_control, centralized_velocity
from .model import StabilityError, euler_stability, euler_step, linearize, simulate

__all__ = [
    'EDGES', 'EDGE_LABELS', 'ConfigError', 'ControlLaw', 'FormationConfig', 'FormationSpec',
    'RealizabilityError', 'SimSettings', 'StabilityError', 'agent_control',
    'centralized_velocity', 'check_realizable', 'classical_mds', 'euler_stability',
    'euler_step', 'linearize', 'load_yaml', 'parse', 'simulate',
]
