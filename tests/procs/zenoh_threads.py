"""Opens two linked zenoh sessions on loopback the way dsim does (port in argv[1]) and prints, as one JSON
line, the names of this process's threads once a sample has crossed the link."""

import glob
import json
import os
import sys
import threading

import zenoh

from dsim.bus import zenoh_config

endpoint = f"tcp/127.0.0.1:{sys.argv[1]}"
a = zenoh.open(zenoh_config({"mode": "peer", "listen": [endpoint]}))
b = zenoh.open(zenoh_config({"mode": "peer", "connect": [endpoint]}))
got = threading.Event()
sub = a.declare_subscriber("dsim-test/threads", lambda sample: got.set())
pub = b.declare_publisher("dsim-test/threads")
for _ in range(200):  # 10 s at most
    pub.put(b"1")
    if got.wait(0.05):
        break
names = [open(task + "/comm").read().strip() for task in glob.glob(f"/proc/{os.getpid()}/task/*")]
print(json.dumps({"received": got.is_set(), "threads": sorted(names)}))
a.close()
b.close()
