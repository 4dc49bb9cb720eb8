# The default deployment: every process, simulated, on this machine.
# `dsim up` starts the processes of one host; see README "hosts.yaml".
session: demo
sync_period_ms: 1.0          # at most one frame per process per ms
zenoh:
  multicast: false           # no multicast scouting: processes find each other through the host router
hosts:
  localhost:
    address: 127.0.0.1       # processes of this host listen here (ephemeral ports)
    router: tcp/127.0.0.1:7447   # the launcher's router; the CLI connects here
    processes:
      tunnel:
        module: processes.tunnel
        driver: sim
        params: {V: 15.0}
      wave:
        module: processes.demo.wave
        restart: {max: 3, backoff_s: 0.5}
      meter:
        module: processes.demo.meter
        job: true            # the session ends when this process ends
        params: {seconds: 10.0}
