# ANYmal B locomotion parameters, as a ROS 2 parameter file (node_name: ros__parameters: ...).
# The ROS nodes load it with --ros-args --params-file; `anymal-lqr run` reads the same file without ROS.
# Values are the paper's (Xin et al., RA-L 2021, Sec. IV) unless marked "ours".

/**:
  ros__parameters:
    control_period_s: 0.0025        # 400 Hz for every module (Fig. 2)
    gait: trot                      # trot | pace | stand
    start_delay_s: 0.5              # ours: stand before the first lift-off [s]
    trot:
      swing_duration_s: 0.3         # T_s
    pace:
      swing_duration_s: 0.22        # 0.44 s pacing period
      transition_steps: 8           # ours: trot steps that narrow the stance before pacing (Fig. 10)
    com_height_m: 0.42              # z_CoM (the MPC and the CoM reference use it)
    gravity_mps2: 9.8               # |g|
    state_source: ground_truth      # ours: what the planner and controller read: ground_truth (the emulator's
                                    # exact state) | estimator (anymal_lqr/estimation, from the emulated sensors)
    numerics: compiled              # ours: the fast path's dynamics terms, linearisation, Newton-Kleinman, the
                                    # footstep MPC's QPs and the state estimator's filter cycle in C++
                                    # (anymal_lqr/native) | python (their oracle); every node the same

footstep_mpc:
  ros__parameters:
    realtime_priority: 50           # ours: realtime SCHED_FIFO priority of the node (0: normal scheduling)
    planner: robust                 # ours: robust (the levers below) | paper (Eqs. (5)-(10) as published)
    velocity_integral_gain_per_s: 1.5         # ours: integral action on the step-mean CoM velocity error
    velocity_integral_error_window_mps: 0.15  # ours: only step-mean errors up to this are integrated [m/s]
    velocity_integral_limit_mps: 0.2          # ours: bound on the bias added to the MPC's velocity [m/s]
                                    # (a 0.2 m/s lateral command was tracked at 0.16 without it, 0.200 with)
    step_timing_enabled: true                 # ours: choose the next touchdown time every cycle
                                              # (Khadiv et al., T-RO 2020; anymal_lqr/planning/step_timing.py)
    step_timing_candidate_spacing_s: 0.025    # ours: candidates t0, t0 - 0.025, ... [s]
    step_timing_min_swing_s: 0.15             # ours: shortest adapted swing [s]
    step_timing_min_remaining_s: 0.02         # ours: nearest candidate touchdown [s]
    step_timing_time_weight: 30.0             # ours: cost of an earlier touchdown, per s^2 (100: 1 of 16
                                              # listed and 2 of 8 unlisted single pushes fell; 30: none)
    step_timing_max_advance_rate: 1.0         # ours: gait clock at most 2x time while it advances
    step_timing_min_velocity_error_mps: 0.4   # ours: adapt only while the touchdown velocity of Eq. (6) is off
                                              # the desired one by more than this [m/s] (always on, a 1.4 m/s
                                              # trot lost 0.058 m/s; 0.2 still 0.061; 0.4: 0.005, pushes hold)
    horizon_steps: 3                # N
    velocity_weight: 1000.0         # Q_i
    step_weight: 1.0                # R_i
    kinematic_bound_m: 0.55         # ours: d of Eq. (7) [m]; 0.3 capped the trot near 0.9 m/s (a step at
                                    # 1.2 m/s with T_s = 0.3 is 0.36 m); 0.45 held the capture step after a
                                    # 1 m/s push at mid-swing on the bound (docs/robustness.md)
    foothold_radius_m: 0.41         # r of Eq. (10)
    trot:
      pacing_offset_m: 0.0          # r_y = 0 for trot
      foothold_angle_rad: 0.56      # theta_0
    pace:
      pacing_offset_m: 0.08         # r_y
      foothold_angle_rad: 0.0       # theta_0 = 0 for pacing

trajectory_generator:
  ros__parameters:
    realtime_priority: 60           # ours: realtime SCHED_FIFO priority of the node (0: normal scheduling)
    apex_height_m: 0.08             # ours: swing apex above lift-off [m]
    freeze_before_touchdown_s: 0.05 # ours: the target stops following the foothold freely [s]
    late_retarget_speed_mps: 0.25   # ours, robust planner only: then moves towards it at at most this
                                    # speed [m/s] (0: frozen). 0.25 recovered 42 of 44 lateral >= 1 m/s
                                    # pushes within 2 touchdowns (0: 38); 0.5 raised the 1 m/s trot's friction ratio to 0.99
                                    # (docs/robustness.md)
    late_retarget_until_s: 0.025    # ours: ...until this long before touchdown, then frozen [s]
    touchdown_depth_m: 0.01         # ours: swing spline ends this far below the ground [m]
    max_descent_s: 0.15             # ours: the foot descends from its apex over at most this long [s]
                                    # (over half a long swing it met the ground ~100 ms early and a
                                    # T_s = 0.6 s trot fell; anymal_lqr/planning/swing.py)
    base_height_m: 0.44             # ours: base height above the stance feet [m]
    max_yaw_error_rad: 0.3          # ours: bound on the integrated yaw reference [rad]

controller:
  ros__parameters:
    realtime_priority: 70           # ours: realtime SCHED_FIFO priority of the node (0: normal scheduling)
    base_controller: lqr            # lqr (the paper) | impedance (its baseline)
    q_pose: 1500.0                  # Q = diag(1500 x6, 1 x6)
    q_velocity: 1.0
    r_stance: 0.03                  # R for base and stance legs
    r_swing_factor: 10.0            # R for swing legs is 10x
    linearization: analytic         # ours: analytic KKT derivatives | finite_difference (the paper's)
    riccati: newton_kleinman        # ours: warm-started Newton-Kleinman | care (a fresh CARE)
    fd_step: 1.0e-5                 # central-difference step of Eqs. (19)-(20) (finite_difference)
    swing_kp: 900.0                 # ours: swing Cartesian stiffness [1/s^2]
    swing_kd: 60.0                  # ours: swing Cartesian damping [1/s]
    base_kp_linear: 400.0           # ours: baseline impedance gains
    base_kd_linear: 40.0
    base_kp_angular: 400.0
    base_kd_angular: 40.0
    friction_coefficient: 0.8       # mu of the constraint QP's friction cones
    min_normal_force_n: 5.0         # ours: unilateral-contact margin [N]
    torque_limit_nm: 40.0           # ANYmal's actuator limit
    max_joint_speed_radps: 0.0      # the QP's torque-speed envelope (anymal_lqr/control/actuator_envelope.py):
                                    # a drive turning at w motors only torque_limit_nm (1 - |w| / this); 0: the flat limit (the paper's).
                                    # --hardware anymal sets the drives' hardware.actuator_max_speed_radps, ideal 0
    envelope_lookahead_s: 0.0       # ours: the envelope also at the joint speeds predicted this far ahead [s], the
                                    # command's delay and lag; --hardware anymal: delay_cycles * period + 1 / (2 pi bandwidth)
    latency_compensation_cycles: 0  # ours: predict the state this many cycles ahead (the command's delay)
    qp_objective: acceleration      # ours: Gauss's least constraint, (qdd - qdd_m)^T M (qdd - qdd_m) | torque: ||tau - tau_m||^2
    qp_torque_regularization: 1.0e-3  # ours: eps on ||tau - tau_m||^2 beside the acceleration energy

emulator:
  ros__parameters:
    realtime_priority: 80           # ours: realtime SCHED_FIFO priority of every thread of the node, in data-flow
                                    # order (the hardware first); a robot's control processes run so. Needs CAP_SYS_NICE
                                    # or an rtprio limit; without it the node warns and runs normally; 0: normal scheduling
    substeps: 5                     # ours: 0.5 ms physics steps
    ground_friction: 0.8            # ours: MuJoCo ground/foot friction
    torque_limit_nm: 40.0
    # Fault injection (issue 7, docs/reliability.md); these defaults disable every fault. Seeded and
    # deterministic (anymal_lqr/sim/faults.py, which also gives the ANYmal-typical noise levels and sources).
    fault_seed: 0                               # seed of the drop and noise streams
    fault_state_drop_probability: 0.0           # a lost state: the last command is applied and time advances
    fault_command_delay_cycles: 0               # apply the command received this many cycles earlier
    fault_joint_position_noise_rad: 0.0         # std of white noise on /joint_states position [rad]
    fault_joint_velocity_noise_radps: 0.0       # ... velocity [rad/s]
    fault_base_position_noise_m: 0.0            # std on /odom position [m] (state-estimation error)
    fault_base_orientation_noise_rad: 0.0       # std per axis of a random rotation of /odom, /imu/data [rad]
    fault_base_linear_velocity_noise_mps: 0.0   # std on /odom linear velocity [m/s]
    fault_base_angular_velocity_noise_radps: 0.0  # std on /odom and /imu/data angular velocity [rad/s]
    fault_accelerometer_noise_mps2: 0.0         # std on /imu/data linear acceleration [m/s^2]
    # Emulated hardware (issue 17, anymal_lqr/sim/hardware.py, which gives the sources): hardware_profile
    # ideal (exact sensors, instant torque) | anymal (the values below). `anymal-lqr run --hardware` sets it.
    hardware_profile: ideal
    hardware:
      gyro_noise_density_radps_sqrthz: 1.745e-4   # 0.01 deg/s/sqrt(Hz), Xsens MTi-100 (MT0605P)
      gyro_bias_radps: 4.85e-5                    # 10 deg/h in-run bias stability, MTi-100
      accel_noise_density_mps2_sqrthz: 5.88e-4    # 60 ug/sqrt(Hz), MTi-100
      accel_bias_mps2: 1.47e-4                    # 15 ug in-run bias stability, MTi-100
      orientation_error_rad: 4.36e-3              # 0.25 deg dynamic roll/pitch accuracy, MTi-100
      orientation_error_correlation_s: 2.0        # ours: correlation time of that error [s]
      encoder_bits: 16                            # ANYdrive absolute output encoder (Hutter et al., IROS 2016)
      joint_velocity_noise_radps: 0.02            # ours: the encoder differentiated at 400 Hz, filtered
      actuator_bandwidth_hz: 70.0                 # ANYdrive torque control bandwidth "> 70 Hz" (Hutter et al. 2016)
      actuator_delay_cycles: 1                    # ours: the command reaches the drives one cycle later
      actuator_peak_torque_nm: 40.0               # "SEAs with maximum torque of 40 N m" (the paper, Sec. IV)
      actuator_max_speed_radps: 12.0              # ANYdrive max. speed as we read Hutter et al. (IROS 2016)
      joint_coulomb_friction_nm: 0.3              # ours: output-side dry friction (hardware.py says why)
      joint_viscous_friction_nms_per_rad: 0.05    # ours: output-side viscous friction

state_estimator:                    # contact-aided linear KF (anymal_lqr/estimation/state_estimator.py); all ours
  ros__parameters:
    realtime_priority: 75           # ours: realtime SCHED_FIFO priority of the node (0: normal scheduling)
    accel_noise_mps2_sqrthz: 0.5      # process noise of the base velocity [m/s^2/sqrt(Hz)]
    position_noise_m_sqrts: 1.0e-3    # process noise of the base position [m/sqrt(s)]
    stance_foot_noise_mps_sqrthz: 0.01  # a stance foot's drift [m/s/sqrt(Hz)]
    swing_foot_noise_mps_sqrthz: 5.0  # a swing foot, unmodelled [m/s/sqrt(Hz)]
    kinematic_position_noise_m: 0.005 # foot position from the leg kinematics [m]
    kinematic_velocity_noise_mps: 0.05  # base velocity from one stance leg [m/s]
    foot_height_noise_m: 0.005        # a stance foot's height on flat ground [m]
    contact_settle_s: 0.02            # trust a foot this long after it entered stance [s]
    contact_gate_chi2: 16.27          # drop a stance foot's velocity beyond this chi^2 (3 dof, 99.9 %)
    estimator_gravity_mps2: 9.81      # |g| of the accelerometer model (MuJoCo's)
    max_joint_step_rad: 0.2           # a larger change within one cycle is a jump: input rejected [rad]
    max_orientation_step_rad: 0.2     # same for the IMU orientation [rad]
    initial_velocity_std_mps: 0.1     # prior at start-up
    initial_position_std_m: 0.01
    imu_timeout_s: 0.02               # an IMU reading this much older than the joint state is stale [s]

viewer:                             # optional: plan markers and Foxglove (anymal-lqr-launch --viewer, --foxglove)
  ros__parameters:
    rate_hz: 20.0                   # ours: /viewer/plan_markers and the Foxglove stream, wall time [Hz]
    foxglove: false                 # --foxglove [PORT] turns the WebSocket server on
    foxglove_host: 127.0.0.1        # loopback only unless --foxglove-host says otherwise
    foxglove_port: 8765             # Foxglove's default port

bridge:                             # optional zenoh bridge (anymal-lqr-launch --bridge; README "Remote operator")
  ros__parameters:
    namespace: anymal               # zenoh keys <namespace>/<topic> (zenoh-bridge-ros2dds convention)
    listen_endpoint: tcp/127.0.0.1:7447   # loopback only; open it up only together with auth and ACL
    forward_topics: [/odom, /joint_states, /footstep_mpc/gait_phase, /footstep_mpc/footholds, /footstep_mpc/command,
                     /controller/lqr_gain, /diagnostics]
    forward_rates_hz: [50.0, 50.0, 50.0, 10.0, 10.0, 10.0, 50.0]   # wall-time rate limits, one per topic [Hz]
                                    # (/joint_states goes with the forwarded /odom, its rate is unused);
                                    # /diagnostics passes a burst of one status per node
    cmd_vel_max_rate_hz: 50.0       # operator -> robot rate limits [Hz]; the operator sends 10 Hz
    gait_max_rate_hz: 2.0
    max_payload_bytes: 1024         # a Twist is 52 bytes
    auth_dictionary_file: ""        # e.g. /etc/anymal_lqr/zenoh_users.txt with lines user:password
    acl_enabled: false              # needs auth_dictionary_file
    acl_users: [operator]
