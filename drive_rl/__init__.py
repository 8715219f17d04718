"""drive-rl: reinforcement learning for automated-driving behavior planning.

Importing the package registers ``drive_rl/Driving-v0`` with gymnasium and imports no simulator,
no torch and no rerun.
"""

import gymnasium as _gym

__version__ = "0.1.0"

if "drive_rl/Driving-v0" not in _gym.registry:
    _gym.register(id="drive_rl/Driving-v0", entry_point="drive_rl.env.driving_env:DrivingEnv")
