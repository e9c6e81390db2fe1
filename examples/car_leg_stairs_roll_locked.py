"""A task of one's own, declared in a file: car-leg-stairs with a walker whose hip roll is free.

The registered task's walker locks the hip roll at -30 deg, which leaves the knee (+-45 deg) as
the only way to lift a foot: 0.49 m of travel against the 0.4 m riser. Here only the wheels and
the steering are locked, so each leg steps with three joints (pitch, roll, knee). Everything
else (robot, map, curriculum, horizon, PPO parameters) is the registered task's.

  python train/primitive.py --task examples/car_leg_stairs_roll_free.py --subtask 1 --configuration expert
  python scripts/evaluate.py --task examples/car_leg_stairs_roll_free.py --policy RUN --mode primitive --subtask 1
"""

import dataclasses

from l2r_warp.task import Configuration
from tasks import car_leg

WALKER = Configuration("walker-roll-free", {j: a for j, a in car_leg.WALKER.locks.items() if not j.endswith("_roll")})

plane, stairs = car_leg.STAIRS.subtasks
TASK = dataclasses.replace(car_leg.STAIRS, id="car-leg-stairs-roll-free",
                           subtasks=[plane, dataclasses.replace(stairs, expert=WALKER)])
