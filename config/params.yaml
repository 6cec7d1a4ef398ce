# Documented defaults of every node of the graph, in ROS 2 params-file form.
# `wheelrail-monitor run --params FILE` merges further files over this one (later wins), and
# each node's console script takes it with `--ros-args --params-file config/params.yaml`.
# Descriptions and ranges: `ros2 param describe <node> <name>` on a full ROS install, or the
# node modules' docstrings (wheelrail_monitor/ros/nodes/*.py) and docs/ros_interface.md.

/**:
  ros__parameters:
    rate: 200.0                 # IMU sampling rate [Hz], shared by every node (10 .. 2000)
    control_rate: 200.0         # traction control rate [Hz]; divides rate
    wheelset_file: ""           # wheelset parameters (empty: config/wheelset.yaml)
    # use_sim_time (rclpy's, default false: a live IMU graph runs on system time); `run` sets it
    # true for every node but wheelset_sim, the clock (docs/ros_interface.md, "Time").

wheelset_sim:
  ros__parameters:
    speedup: 1.0                # simulated seconds per wall second (0: as fast as possible)
    scenario_file: ""           # scenario YAML (empty: config/scenario_default.yaml)
    curve: ""                   # one rail condition for the whole run instead of a scenario
    duration: 0.0               # simulated seconds (0: the scenario's)
    seed: -1                    # random seed (-1: the scenario's)
    frame_id: wheelset_imu      # frame_id of the IMU messages
    clock_rate: 100.0           # /clock rate [Hz of simulated time]; divides rate
    truth_rate: 20.0            # /wheelset/true_adhesion rate [Hz]; divides rate
    torque_timeout: 0.5         # wall seconds to wait for a torque reply before going on
    wait_for_subscribers: 0     # IMU subscribers to wait for before the scenario starts
    wait_for_controller: false  # wait for a torque publisher before the scenario starts
    wait_for_start: false       # wait for a call of /wheelset_sim/start (std_srvs/Trigger)
    graph_timeout: 30.0         # wall seconds of waiting for the graph before starting anyway
    track_scale: 1.0            # track irregularity amplitude multiplier (0: perfect track)
    max_steps_per_tick: 400     # most samples simulated per 1 ms timer tick

kalman_bank:
  ros__parameters:
    decimation: 10              # IMU samples per /estimator/residuals message
    poll_period: 0.02           # seconds between two drains of the IMU queue besides the one on each speed message
    design_curves: [C_A, C_C, C_H, C_F]  # design curves of filters 1..4 (docs/estimator.md)
    operating_fraction: 0.99    # operating point on each design curve, fraction of its peak
    model_noise: 1.0e-6         # model-error intensity [(m/s^2)^2 s]
    track_noise_scale: 0.01     # multiplier on the track-input intensity pi A_a v
    speed_min: 3.0              # below this speed [m/s] the filters hold
    initial_speed: 30.0         # speed until the first /vehicle/speed message [m/s]
    speed_wait: 1.0             # wall seconds an IMU sample waits for the speed of its stamp
    max_yaw_rate: 2.0           # |yaw rate| beyond this is rejected [rad/s]
    max_lat_acc: 50.0           # |lateral acceleration| beyond this is rejected [m/s^2]
    frame_id: ""                # expected IMU frame_id (empty: any)
    gap_reset: 0.1              # a gap in the IMU stamps longer than this resets the filters [s]
    diagnostics_period: 1.0     # seconds between diagnostics

residual_rms:
  ros__parameters:
    window: 1.0                 # RMS window dT [s] (eq. 4)
    decimation: 10              # residual samples per output: 200 Hz / 10 = 20 Hz estimates
    filters: 4                  # filters in the bank
    gap_reset: 0.1              # a gap longer than this empties the window [s]
    diagnostics_period: 1.0     # seconds between two /diagnostics messages

fis_estimator:
  ros__parameters:
    fis_file: ""                # FIS definition (empty: config/fis.yaml)
    torque_window: 0.25         # averaging window of the torque input [s]
    torque_wait: 1.0            # wall seconds a residual message waits for its torque
    low_adhesion_threshold: 0.08  # estimates below this are reported WARN (low adhesion)
    stale_timeout: 0.5          # no residual input for this long [wall s]: STALE
    error_after: 1.0            # no rule firing for this long [s of data]: ERROR
    diagnostics_period: 1.0     # seconds between diagnostics
    # what /adhesion/estimate carries: limit (only at the adhesion limit, with /adhesion/lower_bound,
    # /adhesion/at_limit, /adhesion/estimate_interval; docs/estimator.md section 7) or fis (the paper's)
    estimator: limit
    # the at-limit estimator (estimator/limit.py LIMIT_PARAMETERS; read-only)
    hold_time: 0.3              # the controller at the limit this long before an estimate [s]
    settle_time: 0.2            # start of a hold not averaged (the reference slews to the peak) [s]
    limit_window: 0.5           # longest averaging window of the at-limit estimate [s]
    bound_window: 0.25          # averaging window of the lower bound [s]
    min_speed: 3.0              # no estimate or lower bound below this measured speed [m/s]
    min_slip: 0.003             # at the limit the slip is past its zero-torque value by at least this
    steadiness: 0.05            # relative spread of the 50 ms means of the used adhesion allowed
    fallback: withhold          # without /traction/mode: withhold (lower bound only) or secant (slip alone)
    secant_max: 25.0            # fallback secant: |mu| / slip below this is the limit
    budget_axle_load: 0.15      # error budget: axle load without /vehicle/axle_load (relative)
    budget_axle_load_measured: 0.01  # error budget: /vehicle/axle_load (relative)
    budget_torque_gain: 0.03    # error budget: torque gain (relative)
    budget_radius: 0.02         # error budget: rolling radius (relative)
    budget_speed: 0.03          # error budget: speed gain (relative; the slip only)
    budget_peak_distance: 0.01  # error budget: controller below the exact peak (relative, one-sided)
    budget_torque_offset: 0.0   # error budget: torque offset [N m]
    budget_noise: 0.002         # error budget: 1-sigma noise of the estimate (absolute adhesion)

traction_pi:
  ros__parameters:
    crossover: 40.0             # creep-loop crossover [rad/s]
    integral_corner: 8.0        # Ki / Kp [rad/s]
    rate_limit: 150000.0        # maximum rate of rising torque [N m/s]
    cut_rate: 1500000.0         # maximum rate of falling torque [N m/s]
    ramp_rate: 0.08             # creepage ramp while seeking [1/s]
    drop: 0.004                 # relative fall below the maximum that ends seeking
    change: 0.04                # relative change in hold that restarts seeking
    change_time: 0.05           # how long a change must last [s]
    restart_fraction: 0.5       # seeking restarts from this fraction of the creepage
    slew_rate: 1.0              # rate of reference moves [1/s]
    settle_time: 0.15           # time before the change detector is armed [s]
    peak_mismatch: 0.1          # a hold settled this fraction below the seek's maximum seeks again
    mu_filter_tau: 0.03         # low-pass of the observed adhesion [s]
    observer_tau: 0.01          # wheel-acceleration filter of the observer [s]
    max_creep: 0.15             # creepage reference limit
    track_tolerance: 0.003      # creepage tracking tolerance
    seek_blank: 0.05            # ignore time after a restart [s]
    drop_time: 0.015            # how long the drop must last to end seeking [s]
    drop_creep: 0.0015          # creepage past the maximum needed to end seeking
    calibration_delay: 0.3      # zero torque this long (coasting) before the creepage offset is calibrated [s]
    calibration_tau: 1.0        # time constant of that calibration [s]
