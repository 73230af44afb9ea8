# The one topic contract of the anymal_lqr node graph. Nodes, launcher, recorder, bridge and tests read it
# (via `msgs_schema.load()`); nothing else hard-codes a topic name, type or QoS.
# The optional `bridge` node (zenoh, anymal_lqr.remote.zenoh_link) may forward exactly the topics that list it as a
# subscriber, as zenoh key <namespace>/<topic>; it publishes what a remote operator sends on /cmd_vel and /gait.
#
# Conventions used below:
#   leg order      LF, RF, LH, RH          (anymal_lqr.model.Leg)
#   joint order    LF_HAA, LF_HFE, LF_KFE, RF_..., LH_..., RH_...   (anymal_lqr.model.JOINT_NAMES)
#   frames         odom (world, z up, REP-105), base (ANYmal's base link)
#   stamps         header.stamp is the simulated time of the robot state a message was computed from;
#                  Float64MultiArray messages carry it as element 0 ("stamp_s") because they have no header.
#   publisher_state_source  node: source, for a publisher that publishes the topic only with that state_source.
#   derived        true: not on the wire; the bag recorder writes it from the topics it records.
#   qos            reliability: reliable|best_effort, durability: volatile|transient_local, history depth;
#                  realtime_reliability: the reliability in realtime mode (depth 1 then) if it differs.
#                  sensor: the 400 Hz state streams; plan: the plan and references of every cycle. Both are
#                  best-effort in realtime, where every reader takes the newest message (a lost one is a
#                  skipped cycle, counted); a reliable writer's acknowledgements cost a 400 Hz publisher CPU
#                  that 2 cores do not have (realtime, footstep_mpc at 400 Hz, 10 s runs: deadline misses
#                  median 25.7 % of 5 runs reliable, 18.0 % of 7 best-effort; footstep_mpc CPU per cycle
#                  0.74 -> 0.67 ms in alternating pairs; at 50 Hz no difference, 2-3 % either way).
#                  depth 100 (0.25 s of 400 Hz messages at real-time factor 1) for the volatile topics: a reliable
#                  writer repairs a reader's loss only while the sample is still in its history, and a reader
#                  outside the lockstep chain (the launcher, the recorder, a user's echo) that is starved of CPU
#                  falls behind by more than 10 cycles: on CI the floor's launcher stand-in lost 116 of 900
#                  messages with depth 10. The chain itself never has more than a cycle in flight, and realtime
#                  readers keep the newest message only (depth 1), so nothing else changes.

frames:
  world: odom
  base: base
leg_order: [LF, RF, LH, RH]
joint_order: [LF_HAA, LF_HFE, LF_KFE, RF_HAA, RF_HFE, RF_KFE, LH_HAA, LH_HFE, LH_KFE, RH_HAA, RH_HFE, RH_KFE]

qos_profiles:
  sensor: {reliability: reliable, durability: volatile, depth: 100, realtime_reliability: best_effort}
  state: {reliability: reliable, durability: volatile, depth: 100}
  plan: {reliability: reliable, durability: volatile, depth: 100, realtime_reliability: best_effort}
  latched: {reliability: reliable, durability: transient_local, depth: 1}
  command: {reliability: reliable, durability: volatile, depth: 100}

topics:
  - name: /clock
    type: rosgraph_msgs/msg/Clock
    qos: sensor
    rate_hz: 20
    publisher: emulator
    subscribers: []
    semantics: >-
      Simulated time; advances by one 2.5 ms control period per emulator step. Nodes run with use_sim_time.
      Published every clock_period_s of the emulator (default 50 ms: 20 Hz of simulated time), in both modes;
      the stamps of the 400 Hz messages carry the time of each step.

  - name: /joint_states
    type: sensor_msgs/msg/JointState
    qos: sensor
    rate_hz: 400
    publisher: emulator
    subscribers: [footstep_mpc, trajectory_generator, controller, state_estimator, bridge, viewer]
    semantics: >-
      name in joint_order; position [rad], velocity [rad/s], effort = torque applied by the actuators [N m].
      header.stamp = simulated time of the state; header.frame_id = base. state_source ground_truth: the exact
      joint state; estimator: the encoders' readings (the emulator's hardware model).

  - name: /imu/data
    type: sensor_msgs/msg/Imu
    qos: sensor
    rate_hz: 400
    publisher: emulator
    subscribers: [state_estimator]
    semantics: >-
      The IMU as the emulator's hardware model reports it (exact with hardware_profile ideal).
      frame_id base. orientation base->odom; angular_velocity in base [rad/s]; linear_acceleration = proper
      acceleration in base [m/s^2] (+9.81 z at rest). Covariances unknown (-1 in element 0).
      Realtime mode: published only while it has a subscriber.

  - name: /odom
    type: nav_msgs/msg/Odometry
    qos: sensor
    rate_hz: 400
    publisher: [emulator, state_estimator]
    publisher_state_source: {emulator: ground_truth, state_estimator: estimator}
    subscribers: [footstep_mpc, trajectory_generator, controller, bridge, viewer]
    semantics: >-
      The base state the planner and controller use. state_source ground_truth: the emulator's exact state;
      estimator: the state_estimator node's estimate (from /imu/data, /joint_states and the previous cycle's
      gait phase; the emulator does not publish it then). header.frame_id odom, child_frame_id base.
      pose = base pose in odom; twist.linear and twist.angular in base (REP-105), [m/s], [rad/s].
      Covariances: zero from the emulator; from the estimator the diagonals of the position and linear-velocity
      variances, and -1 on the orientation's diagonal when its IMU is stale (not measured, as REP-145's -1):
      the controller then stands in its safe mode.

  - name: /emulator/ground_truth/odom
    type: nav_msgs/msg/Odometry
    qos: sensor
    rate_hz: 400
    publisher: emulator
    publisher_state_source: {emulator: estimator}
    subscribers: []
    semantics: >-
      The emulator's exact base state, published with state_source estimator (with ground_truth it is /odom).
      The launcher's report compares the estimate with it. Same fields and frames as /odom.

  - name: /cmd_vel
    type: geometry_msgs/msg/Twist
    qos: command
    rate_hz: 0
    publisher: [teleop, bridge]
    subscribers: [footstep_mpc]
    semantics: >-
      Desired base velocity in the heading (yaw-only) frame: linear.x, linear.y [m/s], angular.z [rad/s].
      Other fields ignored. Non-finite values are rejected with a warning; values beyond the limits are clamped;
      a command older than 0.5 s (receipt time) ramps to zero.

  - name: /gait
    type: std_msgs/msg/String
    qos: latched
    rate_hz: 0
    publisher: [teleop, bridge]
    subscribers: [footstep_mpc]
    semantics: Gait selection, one of trot, pace, stand. Takes effect at the next support-phase boundary.

  - name: /emulator/push
    type: geometry_msgs/msg/WrenchStamped
    qos: command
    rate_hz: 0
    publisher: teleop
    subscribers: [emulator]
    semantics: >-
      External force on the base, header.frame_id odom, wrench.force [N] (torque ignored), applied at the base
      from receipt for the emulator parameter push_duration_s.

  - name: /footstep_mpc/gait_phase
    type: std_msgs/msg/Float64MultiArray
    qos: plan
    rate_hz: 400
    publisher: footstep_mpc
    subscribers: [trajectory_generator, controller, emulator, state_estimator, bridge, viewer]
    semantics: >-
      The emulator reads it only to measure stance-foot slip; the state_estimator takes the stance set of the
      previous cycle's phase as the feet in contact. Gait phase of this cycle, one dimension labelled gait_phase with 12 elements: [stamp_s,
      stance_LF, stance_RF, stance_LH, stance_RH (1 stance, 0 swing), support_sign (+1 left, -1 right; s of
      Eq. 9), remaining_swing_s (t0), swing_elapsed_s, step_index, transition_fraction (NaN outside the pace
      transition), swing_duration_s, gait (0 trot, 1 pace, 2 stand)].

  - name: /footstep_mpc/command
    type: geometry_msgs/msg/TwistStamped
    qos: plan
    rate_hz: 400
    publisher: footstep_mpc
    subscribers: [trajectory_generator, bridge, viewer]
    semantics: The clamped and ramped velocity command the MPC used this cycle, heading frame (frame_id base).

  - name: /footstep_mpc/zmp_plan
    type: geometry_msgs/msg/PoseArray
    qos: plan
    rate_hz: 400
    publisher: footstep_mpc
    subscribers: [viewer]
    semantics: >-
      frame_id odom. poses[0] = current ZMP p0 (middle of the stance feet), poses[1..N] = optimal ZMPs p1..pN
      (Eqs. 5-9); position.z = mean stance-foot height (FOOT frames); orientation identity. Only p0 while standing.
      Realtime mode: published only while it has a subscriber.

  - name: /footstep_mpc/footholds
    type: geometry_msgs/msg/PoseArray
    qos: plan
    rate_hz: 400
    publisher: footstep_mpc
    subscribers: [trajectory_generator, bridge, viewer]
    semantics: >-
      frame_id odom. Four poses in leg order: the Eq. (10) foothold of each swing leg, the current FOOT-frame
      position of each stance leg; orientation identity.

  - name: /trajectory_generator/reference
    type: trajectory_msgs/msg/MultiDOFJointTrajectory
    qos: plan
    rate_hz: 400
    publisher: trajectory_generator
    subscribers: [controller, viewer]
    semantics: >-
      The whole-body reference one control period ahead, one message per cycle (the controller reads it and the
      gait phase). header.frame_id odom; one point, time_from_start 2.5 ms. joint_names[0] = base: transforms[0] =
      the desired base pose X_d (Eq. 23; rotation from ZYX Euler angles roll, pitch, yaw), velocities[0].linear =
      desired linear velocity in the odom frame [m/s] (the paper's Eq. 16), velocities[0].angular = desired angular
      velocity in the base frame [rad/s], accelerations[0] = the feed-forward base acceleration of the inverse
      dynamics: linear in odom [m/s^2] (LIPM, Eq. 1), angular in base [rad/s^2]. Then one joint per swing leg,
      named by its FOOT frame (e.g. LF_FOOT; none while standing): transforms[i].translation = desired foot
      position [m] (identity rotation), velocities[i].linear [m/s], accelerations[i].linear [m/s^2] (angular
      parts zero). One message instead of three: each delivery costs the 400 Hz graph about 50 us of CPU on
      either side (docs/performance.md).

  - name: /controller/joint_command
    type: sensor_msgs/msg/JointState
    qos: command
    rate_hz: 400
    publisher: controller
    subscribers: [emulator]
    semantics: >-
      Joint torque command: name in joint_order, effort [N m] within +-40, position and velocity empty.
      header.stamp = stamp of the state it was computed from (lockstep matches on it).

  - name: /controller/lqr_gain
    type: std_msgs/msg/Float64MultiArray
    qos: state
    rate_hz: 400
    publisher: controller
    subscribers: [bridge]
    semantics: >-
      [stamp_s] followed by K (Eq. 23) row-major: layout.dim[0] rows=18 label "generalized_force: base x y z
      wx wy wz, then joint_order", layout.dim[1] cols=12 label "state: x y z roll pitch yaw vx vy vz wx wy wz";
      layout.data_offset = 1. Realtime mode: every realtime_gain_period_s of the controller (default 25 ms).

  - name: /controller/contact_forces
    type: std_msgs/msg/Float64MultiArray
    qos: state
    rate_hz: 400
    publisher: controller
    subscribers: [viewer]
    semantics: >-
      Stance contact forces the constraint QP plans at the commanded torques (lambda(tau), Eq. (12)), the
      ground's force on each foot in odom axes [N]: [stamp_s, friction_coefficient (mu of the controller's
      cones)] followed by 4x3 row-major, layout.dim[0] rows=4 label "leg: LF RF LH RH", layout.dim[1] cols=3
      label "force_odom: fx fy fz [N]"; NaN rows for swing legs; layout.data_offset = 2. Realtime mode: every
      realtime_gain_period_s of the controller (default 25 ms).

  - name: /diagnostics
    type: diagnostic_msgs/msg/DiagnosticArray
    qos: state
    rate_hz: 10
    publisher: [emulator, footstep_mpc, trajectory_generator, controller, state_estimator, bridge, viewer]
    subscribers: [bridge]
    semantics: >-
      One DiagnosticStatus per node (name = node name): cycle wall time median/p99 [ms] (cycle_ms_*), the CPU time
      of its thread in the cycle median/p99 [ms] (cycle_cpu_ms_*), cycles, and node specifics
      (controller: qp_failures, lqr_failures, max_friction_ratio; emulator: real_time_factor, deadline_misses,
      deadline_miss_rate, watchdog_active), plus <stage>_median and <stage>_p99 [us] over the last 10 s for the
      node's stages of anymal_lqr.control.cycle.StageTimes (footstep_mpc: footstep_plan_us, mpc_us;
      trajectory_generator: references_us; controller: dynamics_us, linearization_us, riccati_us,
      constraint_qp_us, controller_us).

  # Derived topics: never on the wire. The bag recorder computes them from what it records (nodes publish nothing
  # more), so that viewers (Foxglove, rviz2 with `ros2 bag play`) can draw the robot (anymal_lqr.viewer.transforms.py).
  - name: /tf
    type: tf2_msgs/msg/TFMessage
    qos: sensor
    rate_hz: 400
    publisher: bag_recorder
    subscribers: []
    derived: true
    semantics: >-
      One message per recorded state (the /odom and /joint_states of one stamp), every transform stamped with
      it: odom -> base from /odom, and each revolute joint's parent link -> child link (URDF link names) at the
      /joint_states positions (the URDF's joint origins and axes, as robot_state_publisher). The operator's
      --record bag (zenoh) has one for each forwarded /odom whose /joint_states of the same stamp came too.

  - name: /tf_static
    type: tf2_msgs/msg/TFMessage
    qos: latched
    rate_hz: 0
    publisher: bag_recorder
    subscribers: []
    derived: true
    semantics: The URDF's fixed joints (parent link -> child link), one message at the start of the bag, stamp 0.

  - name: /robot_description
    type: std_msgs/msg/String
    qos: latched
    rate_hz: 0
    publisher: bag_recorder
    subscribers: []
    derived: true
    semantics: >-
      ANYmal B's URDF (example-robot-data) with each link's visual geometry replaced by its own collision
      primitives (boxes, cylinders, spheres of the real link dimensions), so that any viewer draws it without
      the mesh package; one message at the start of the bag.

  - name: /viewer/plan_markers
    type: visualization_msgs/msg/MarkerArray
    qos: state
    rate_hz: 20
    publisher: [viewer, bag_recorder]
    subscribers: []
    derived: true
    semantics: >-
      The plan of one cycle as markers in odom (anymal_lqr/viewer/plan_scene.py), after a DELETEALL marker:
      namespaces footholds (Eq. (10), swing legs), zmp_plan (p0..pN, Eqs. (5)-(9)), swing_path (the rest of each
      swing as the trajectory generator will make it if the foothold stays), support_polygon (stance feet),
      contact_forces (the constraint QP's stance forces, 2 mm per N) and friction_pyramids (the QP's 8-sided
      pyramids, 0.1 m high). header.stamp = the plan's state time. The bag recorder writes it for the states
      stamped on the 20 Hz grid of simulated time (with the newest contact forces recorded by then); the viewer
      node (anymal-lqr-launch --viewer or --foxglove) publishes it live every 1/rate_hz of wall time.

# The viewer node's Foxglove WebSocket stream (anymal-lqr-launch --foxglove [PORT], foxglove-sdk): channels, not
# ROS topics. Open it in Foxglove with docs/foxglove_layout.json.
foxglove_channels:
  - name: /tf
    schema: foxglove.FrameTransforms
    encoding: protobuf
    rate_hz: 20
    semantics: >-
      odom -> base (/odom) and every URDF joint's parent link -> child link at the newest state: the same
      transforms as a bag's /tf and /tf_static.
  - name: /viewer/robot
    schema: foxglove.SceneUpdate
    encoding: protobuf
    rate_hz: 1
    semantics: >-
      ANYmal B's links as their collision primitives (boxes, cylinders, spheres of the URDF), each entity in its
      link's frame; re-sent every second so that a viewer that connects later draws the robot too.
  - name: /viewer/plan
    schema: foxglove.SceneUpdate
    encoding: protobuf
    rate_hz: 20
    semantics: The markers of /viewer/plan_markers as one scene entity per namespace, frame odom.
  - name: /viewer/velocity
    schema: anymal_lqr.Velocity
    encoding: json
    rate_hz: 20
    semantics: >-
      {stamp_s, commanded: {vx, vy, yaw_rate}, measured: {vx, vy, yaw_rate}}: the MPC's ramped command
      (/footstep_mpc/command) against the measured base velocity (/odom), both in the heading frame [m/s, rad/s].
