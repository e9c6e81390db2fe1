"""fly-walk-mount with headings spread +-0.03 rad at the map's start: distinct CPU episodes (the task's
start is deterministic, so on the CPU every world of every seed is the same episode)."""
import dataclasses

from tasks.fly_walk import MOUNT

TASK = dataclasses.replace(MOUNT, id='fly-walk-mount-yaw', start_yaw=0.03)
