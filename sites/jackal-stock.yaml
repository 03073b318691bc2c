# fieldnav site file: aldrich-park on a STOCK Jackal (motors over the MCU's rosserial link)
# Cells are (row, col); row 0 is the southern edge, col 0 the western edge before rotation.
# Every parameter below is at its SPEC default unless noted; see README for their meaning.
name: jackal-stock

# Latitude/longitude (WGS-84, degrees) of cell (0, 0).
datum:
  lat: 33.645900000
  lon: -117.842700000

# Added to the IMU's yaw to get a compass heading (magnetic declination + mounting).
heading_offset_deg: 11.6

grid:
  rows: 7
  cols: 7
  spacing_m: 4.7                  # distance between neighbouring waypoints
  rotation_deg: 0                 # counter-clockwise from east, about cell (0, 0)
  exclude: []                     # [row, col] cells that cannot be visited (buildings, ponds)

costs:
  maps: [current, obstacle]       # cost maps learned; one is chosen at random per trial
  current:
    scale: 10                     # eq. 7: (mean(min(I_left, I_right)) * scale)^2
  obstacle:                       # eq. 8: 4 * (time with an obstacle / segment time) + 1
    fov_deg: 100                  # front field of view, centred ahead
    min_consecutive: 15           # beams in a row that make an obstacle
    min_range: 0.05
    max_range: 0.9                # metres

learning:
  rate: 0.5                       # delta of the E-Prop rule (eq. 5)
  tau: 25                         # eligibility time constant in steps (eq. 6)
  eligibility: target             # target (e of the entered cell, eq. 5) or source
  initial_weight: 1

exploration:                      # Lévy-flight destinations (Mantegna)
  beta: 1.5
  step_scale: 3                   # cells
  max_draws: 1000

navigation:
  obstacle_avoidance: true
  speed: 0.5                      # m/s
  turn_rate: 0.75                 # rad/s, rotating in place
  steer_rate: 0.75                # rad/s while driving
  arrival_radius: 1               # m
  waypoint_timeout: 45            # s; the trial ends early
  stale_after: 0.5                # s without fresh data stops the robot
  require_lidar: true             # a LiDAR silent for stale_after stops the robot too

analysis:
  min_separation: 4               # Chebyshev distance of analysed pairs

# The robot's devices (used by explore and doctor; explore --sim replaces the endpoints).
# A STOCK Jackal: motors, the MCU's IMU and (with the GPS option) its NMEA all reach the computer
# through the MCU's USB serial link, speaking rosserial. Stop jackal_node first (it holds
# /dev/jackal): `sudo systemctl stop ros` on a Clearpath image. See README "Running on a stock
# Jackal".
devices:
  gnss:
    # The GPS option is wired to the MCU: its NMEA arrives as navsat/nmea_sentence over rosserial.
    # Delete `source` and give `port:` (and the NovAtel settings of aldrich-park.yaml) to use a
    # receiver on its own serial port instead.
    source: jackal-mcu
    expected_hz: 10               # a Garmin GPS 18x (Clearpath's option) sends 1 Hz: set 1
  imu:                            # MicroStrain 3DM-GX5, MIP (the MCU's own IMU has no heading)
    port: /dev/ttyACM0
    baud: 115200
    rate_hz: 100
    expected_hz: 100
  lidar:                          # SICK LMS111
    host: 192.168.131.20
    port: 2111
    cola: b                       # a (ASCII) or b (binary)
    mount_yaw_deg: 0              # yaw of the sensor's 90-degree beam from robot forward
    expected_hz: 50
  motors:                         # the MCU, as jackal_node's rosserial server would talk to it
    protocol: jackal-mcu
    port: /dev/jackal             # udev link to the MCU's USB serial
    baud: 115200
    track_m: 0.376
    wheel_radius_m: 0.098
    control_hz: 50                # cmd_drive (mode 0, wheel rad/s) every control tick
    expected_hz: 50               # feedback rate
    command_timeout_s: 0.5        # zero the wheels when commands stop
    feedback_timeout_s: 0.5       # zero the wheels when feedback stops
    resync_after_s: 1.0           # re-request topics after this much silence (MCU reset)
    negotiate_timeout_s: 5.0
    imu: false                    # true: also deliver the MCU's imu/data_raw (gyro + accel)

# The simulated world (fieldnav explore --sim, fieldnav sim show): a file next to this one,
# or the mapping itself (format: fieldnav/sim/world.py).
sim: aldrich-park.sim.yaml
