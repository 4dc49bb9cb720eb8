# The lab deployment (README "Running on a real rig"): the paper's three PCs, every device on its real driver.
# On each PC: `dsim up hosts.lab.yaml` (the host is picked by its hostname; or --host rig|vision|optimisation).
# Addresses, ports and device paths are this file's assumptions: change them to your lab's.
session: lab
sync_period_ms: 1.0
zenoh:
  mode: peer                 # processes link to each other directly, across the PCs too
  multicast: false           # no scouting on the lab network: the routers below know each other
hosts:
  rig:                       # the rig PC, beside the tunnel: every device with a cable
    hostnames: [rig-pc]
    address: 192.168.10.1
    router: tcp/192.168.10.1:7447
    connect: [tcp/192.168.10.2:7447, tcp/192.168.10.3:7447]
    processes:
      tunnel:                # pitot-static transducer and thermometer, ASCII lines on RS-232
        module: processes.tunnel
        driver: pitot
        params: {V: 15.0, pitot_port: /dev/ttyUSB2, pitot_baud: 9600, p_pa: 101325.0}
      balance:               # the 6-component balance's DAQ streams UDP frames to this PC at 1 kHz
        module: processes.balance
        realtime: 25            # SCHED_FIFO (README, hosts.yaml)
        driver: stream
        params:
          stream_source: udp://192.168.10.1:5005
          stream_fields: <I6f
          stream_channels: [1, 2, 3, 4, 5, 6]
          # from the balance's calibration certificate: [Fx, Fy, Mz] (N, N, N m) per mV/V of each bridge
          stream_calibration: [[100.0, 0, 0, 0, 0, 0], [0, 100.0, 0, 0, 0, 0], [0, 0, 10.0, 0, 0, 0]]
          # bridges on an NI DAQ instead: driver: daqmx, daqmx_channels: Dev1/ai0:5 (and daqmx_grpc:
          # "host:port" when the DAQ sits in another PC running NI gRPC Device Server)
      turntable:             # positioning drive on RS-232 (processes/turntable/ascii_protocol.py)
        module: processes.turntable
        realtime: 30            # SCHED_FIFO (README, hosts.yaml)
        driver: rs232
        params: {table_port: /dev/ttyS0, table_baud: 115200, psi_rate_max_dps: 10.0, estop_required: true}
      servos:                # 12 Dynamixel X servos on RS-485 (FTDI adapter, latency timer 1 ms)
        module: processes.servos
        realtime: 30            # SCHED_FIFO (README, hosts.yaml)
        driver: dynamixel
        params:
          dynamixel_port: /dev/ttyUSB0
          dynamixel_baud: 1000000
          dynamixel_ids: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
          dynamixel_offset_deg: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
          dynamixel_direction: [1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1]
          estop_required: true   # held until the e-stop process is heard
      estop:                 # beside the actuators: a lost link to it stops them too; stays pressed across a restart
        module: processes.estop
        realtime: 40            # SCHED_FIFO (README, hosts.yaml)
        params: {latch_file: runs/estop.json}
  vision:                    # the vision PC: the five cameras on USB3
    hostnames: [vision-pc]
    address: 192.168.10.2
    router: tcp/192.168.10.2:7447
    connect: [tcp/192.168.10.1:7447, tcp/192.168.10.3:7447]
    processes:
      vision:                # blobs, triangulation, F_B: vision.z at the cameras' rate
        module: processes.vision
        realtime: 20            # SCHED_FIFO (README, hosts.yaml)
        driver: opencv
        params:
          # calibration: your rig's, from tools/calibrate_cameras.py (this default is the simulated cameras')
          opencv_sources: [/dev/video0, /dev/video2, /dev/video4, /dev/video6, /dev/video8]
          labelled: false
  optimisation:              # the optimisation PC: control, the experiment, the record
    hostnames: [opt-pc]
    address: 192.168.10.3
    router: tcp/192.168.10.3:7447
    connect: [tcp/192.168.10.1:7447, tcp/192.168.10.2:7447]
    processes:
      control:
        module: processes.control
        realtime: 20            # SCHED_FIFO (README, hosts.yaml)
        params: {mode: adaptive}
      trainer:
        module: processes.trainer
      recorder:
        module: processes.recorder
      optimiser:
        module: processes.optimiser
        job: true
        params: {matrix: matrices/paper.yaml}
