"""Scripted robosuite demonstrations recorded as LeRobot datasets.

Only the catalogue is imported here; robosuite itself is imported when an environment is made.
"""

from uniskill_data.robosuite.catalog import CAMERAS, ROBOTS, TASKS, RobosuiteError

__all__ = ["CAMERAS", "ROBOTS", "TASKS", "RobosuiteError"]
