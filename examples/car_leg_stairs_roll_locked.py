"""A task of one's own, declared in a file: car-leg-stairs with a walker whose hip roll is locked.

The legged walker (examples/car_leg_stairs_legged_walker.py) locks the wheels and the steering,
so each leg steps with three joints (pitch, roll, knee). This one also locks the hip roll at
-30 deg (legs angled down), as the first registered walker did. The knee (+-45 deg) is then the
only way to lift a foot: 0.49 m of travel against the 0.4 m riser. Everything else (robot, map, curriculum, horizon, PPO
parameters) is the registered task's, but its actions stay motor commands (the registered climber's
are servo targets since session 25), as in its runs.

  python train/primitive.py --task examples/car_leg_stairs_roll_locked.py --subtask 1 --configuration expert
  python scripts/evaluate.py --task examples/car_leg_stairs_roll_locked.py --policy RUN --mode primitive --subtask 1
"""

import dataclasses

from l2r_warp.robot import deg
from l2r_warp.task import Configuration
from tasks import car_leg

# roll about +x: -30 deg on the left legs (+y) and +30 deg on the right ones both angle the leg down
ROLLS = {f"{leg}_roll": deg(-30) if leg.endswith("l") else deg(30) for leg in ("fl", "fr", "rl", "rr")}
WALKER = Configuration("walker-roll-locked", {**car_leg.LEGGED_WALKER.locks, **ROLLS})

plane, stairs = car_leg.STAIRS.subtasks
TASK = dataclasses.replace(car_leg.STAIRS, id="car-leg-stairs-roll-locked",
                           subtasks=[plane, dataclasses.replace(stairs, expert=WALKER, servo={}, warm_start=None)])
