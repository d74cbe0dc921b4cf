"""Child process for tests: a zenoh router (a router-mode session) from the JSON5 config in argv[1], until killed."""

import signal
import sys
import time

import zenoh

session = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
print("router up", flush=True)
while True:
    time.sleep(0.5)
