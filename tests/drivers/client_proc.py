"""Child process for tests: connect a ZenohRobotDriver, send the trajectory in argv[3] (JSON file), then sleep
(or, with argv[4] == "wait", wait for its end, print the status, disconnect and exit the way the `cell` command
does; "teardown" is printed if the interpreter's own teardown ran)."""

import atexit
import json
import sys
import time

import numpy as np

from drivers.base import JointTrajectory
from drivers.client import ZenohRobotDriver
from drivers.zenoh_config import exit_process

cell_id, endpoint, path = sys.argv[1:4]
d = json.loads(open(path).read())
traj = JointTrajectory(tuple(d["joint_names"]), np.array(d["times"]), np.array(d["positions"]),
                       np.array(d["velocities"]), np.array(d["accelerations"]))
drv = ZenohRobotDriver(cell_id, connect=[endpoint])
drv.connect(timeout_s=5.0)
handle = drv.execute_async(traj)
print("accepted", handle.trajectory_id, flush=True)
if sys.argv[4:] == ["wait"]:
    atexit.register(lambda: print("teardown", flush=True))
    print(handle.wait(30.0).status.value, flush=True)
    drv.disconnect()
    print("disconnected", flush=True)
    sys.exit(exit_process(0))
time.sleep(30)             # the test kills us long before this
