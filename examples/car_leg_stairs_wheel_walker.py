"""A task of one's own, declared in a file: car-leg-stairs with a stair climber that keeps its wheels.

The registered task's walker locks the wheels and the steering, so it climbs on 12 leg joints
alone, with the tires as feet. This one locks only the steering (straight ahead): the wheels stay
driven, so the robot can roll up to a riser and push against it while a leg lifts its wheel onto
the tread (16 joints: pitch, roll, knee and wheel of each leg). A tire (r 0.2) alone cannot roll
up a 0.4 m riser; on the curriculum's low stairs (rise 0.4 x scale) it can, which is where such a
primitive first makes progress. Everything else (robot, map, curriculum, horizon, PPO parameters)
is the registered task's.

  python train/primitive.py --task examples/car_leg_stairs_wheel_walker.py --subtask 1 --configuration expert
  python scripts/evaluate.py --task examples/car_leg_stairs_wheel_walker.py --policy RUN --mode primitive --subtask 1
"""

import dataclasses

from l2r_warp.task import Configuration
from tasks import car_leg

WALKER = Configuration("wheel-walker", {f"{leg}_steer": 0.0 for leg in ("fl", "fr", "rl", "rr")})

plane, stairs = car_leg.STAIRS.subtasks
TASK = dataclasses.replace(car_leg.STAIRS, id="car-leg-stairs-wheel-walker",
                           subtasks=[plane, dataclasses.replace(stairs, expert=WALKER)])
