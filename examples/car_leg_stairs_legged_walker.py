"""A task of one's own, declared in a file: car-leg-stairs with a stairs walker on legs alone.

The registered task's stair climber locks only the steering and keeps its wheels driven. This one
also locks the four wheels, as the registered walker did until 2026-12-16, so it climbs on 12 leg
joints (pitch, roll, knee of each leg) with the tires as feet. Side by side on one H200 (RESULTS.md,
600 s each at 4096 worlds with the curriculum), it fell back to the curriculum's near-flat stairs
and did not climb at full height. Everything else (robot, map, curriculum, horizon, PPO
parameters) is the registered task's, but its actions stay motor commands (the registered climber's
are servo targets since session 25), as in those runs.

  python train/primitive.py --task examples/car_leg_stairs_legged_walker.py --subtask 1 --configuration expert
  python scripts/evaluate.py --task examples/car_leg_stairs_legged_walker.py --policy RUN --mode primitive --subtask 1
"""

import dataclasses

from tasks import car_leg

plane, stairs = car_leg.STAIRS.subtasks
TASK = dataclasses.replace(car_leg.STAIRS, id="car-leg-stairs-legged-walker",
                           subtasks=[plane, dataclasses.replace(stairs, expert=car_leg.LEGGED_WALKER, servo={}, warm_start=None)])
