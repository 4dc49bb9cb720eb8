# The default deployment: every process, simulated, on this machine.
# `dsim up` starts the processes of one host; see README "hosts.yaml". To swap a twin for its real
# device, change its `driver` (issue 7); to move a process to another PC, move it under that host.
# `realtime: N`: the timed loops run SCHED_FIFO at priority N (the e-stop highest, the actuators next, then
# the cameras, the balance, vision and control, then the plant twin), before every other process; without
# root or CAP_SYS_NICE each says so and runs at normal priority.
session: rig
sync_period_ms: 1.0          # at most one frame per process per ms
zenoh:
  multicast: false           # no multicast scouting: processes find each other through the host router
hosts:
  localhost:
    address: 127.0.0.1       # processes of this host listen here (ephemeral ports)
    router: tcp/127.0.0.1:7447   # the launcher's router; the CLI connects here
    processes:
      # --- the simulated rig (DESIGN §3, §5): physical twins
      tunnel:                # free stream: tunnel.V, tunnel.rho at 10 Hz
        module: processes.tunnel
        params: {V: 15.0}
      windtunnel:            # the aerodynamic plant on the true shape and angle (sim only)
        module: processes.windtunnel
        realtime: 10
        params: {preset: physical}   # or `paper`: drag reductions near the paper's Table III
      balance:               # balance.F [Fx, Fy, Mz] at 1 kHz in the balance frame
        module: processes.balance
        realtime: 25
        driver: sim
      turntable:             # opt.psi_ref -> table.psi at 200 Hz; hides eps_true
        module: processes.turntable
        realtime: 30
        driver: sim
        params: {estop_required: true}   # stopped until the e-stop below is heard
      servos:                # control.theta_cmd -> servos.theta, truth.z at 200 Hz
        module: processes.servos
        realtime: 30
        driver: sim
        params: {estop_required: true}
      cameras:               # 2-D centroids of 15 markers in 5 cameras at 250 Hz
        module: processes.cameras
        realtime: 26           # above its consumers (vision, control) and the balance: the fastest timed loop
        driver: sim
      estop:                 # estop.active: `dsim set estop.active true` holds the servos and stops the table
        module: processes.estop
        realtime: 40
      # --- sensing
      vision:                # cameras.centroids -> vision.z [12] mm in F_B, at the cameras' 250 Hz
        module: processes.vision
        realtime: 20
        driver: sim
      # --- control
      control:               # opt.z_ref, vision.z -> control.theta_cmd (the jig until the optimiser commands)
        module: processes.control
        realtime: 20
        params: {mode: adaptive}
      # --- the experiment (paper §III, Table I): the test matrix through the rig, Algorithm 1
      trainer:               # opt.sample -> the onboard model (two RBF networks), retrained on each sample
        module: processes.trainer
      recorder:              # the experiment's variables to runs/<id>/recording.mcap
        module: processes.recorder
      optimiser:             # runs the matrix; writes runs/<id>/ with report.md, summary.json, figures
        module: processes.optimiser
        job: true            # the session ends when the experiment does
        params: {matrix: matrices/quick.yaml}   # matrices/paper.yaml: the paper's full protocol
