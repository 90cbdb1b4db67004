# The paper's Case 1 (Sect. 4.2) as a real-time loopback run (HIL rehearsal): `ground-station run FILE`
# starts the simulated fleet as a child process; commands and reports travel over the real protocols on
# 127.0.0.1 and the mocap arrives as NatNet datagrams from the emulator. Exactly the lab path, robots replaced:
# one Qball-X4 leader, two QGV followers, triangle formation (0.75 m, 120°) and (0.75 m, 240°).
version: 1
experiment: paper_case1_hil
description: "Paper Case 1 in real time: fleet in its own process over MAVLink, CAN (socketcand) and Zenoh, NatNet mocap"
mode: realtime
seed: 1
duration_s: 60

defaults:
  ugv:
    limits: {wheel_speed_radps: 12.0, safety_radius_m: 0.2}

vehicle_types:
  qball_x4:
    kind: uav
    physical: {mass_kg: 1.4, jxx_kgm2: 0.03, jyy_kgm2: 0.03, jzz_kgm2: 0.04, arm_m: 0.2,
               k_thrust_n: 120.0, k_yaw_nm: 4.0, motor_bw_radps: 15.0}
    limits: {pwm_min: 0.0, pwm_max: 0.05, max_tilt_deg: 15}
  qgv:
    kind: ugv
    physical: {wheel_radius_m: 0.05, half_track_m: 0.12}

vehicles:
  - name: leader
    type: qball_x4
    rigid_body_id: 1
    transport: mavlink+udpout://127.0.0.1:14661?sysid=1&key_file=config/keys/sim_leader.key
    forward_mocap: true   # ATT_POS_MOCAP to the autopilot, as a PX4/ArduPilot vehicle would want
    initial_pose: {x_m: -0.5652, y_m: 0.4467, z_m: 0.0, heading_deg: 0}
  - name: f1
    type: qgv
    rigid_body_id: 2
    transport: can+socketcand://127.0.0.1:29661?channel=vcan0
    initial_pose: {x_m: -1.1, y_m: 0.98, heading_deg: 45}
  - name: f2
    type: qgv
    rigid_body_id: 3
    transport: zenoh://127.0.0.1:7661?mode=peer&prefix=ftcc&listen=tcp/127.0.0.1:7661
    initial_pose: {x_m: -1.1, y_m: 0.0, heading_deg: 60}

formation:
  leader: leader
  shapes:                       # Fig. 5: the shape the leader sends for one survivor
    1: [{distance_m: 0.75, angle_deg: 90}]
  followers:
    f1: {distance_m: 0.75, angle_deg: 120}
    f2: {distance_m: 0.75, angle_deg: 240}

trajectory:
  takeoff_height_m: 1.0
  takeoff_start_s: 1.0
  takeoff_duration_s: 4.0
  path_start_s: 8.0
  yaw_deg: 0
  # A slow circle inside the 4 m × 4 m lab; the leader first moves to the nearest point of it.
  path: {type: circle, center_m: [0.0, 0.0], radius_m: 0.7, speed_mps: 0.08, laps: 1.0}

controller:
  rate_hz: 50
  uav_inner_multiple: 4

simulation:
  physics_rate_hz: 1000
  mocap: {rate_hz: 200, noise_pos_m: 0.0002, noise_rot_deg: 0.05, latency_s: 0.004, dropout_prob: 0.0}
  # Severe: the left wheel of f2 loses 90 % at t = 25 s (gamma >= 0.7).
  faults: [{t_s: 25.0, vehicle: f2, gamma: [0.0, 0.9]}]

mocap:
  source: natnet://127.0.0.1:15661?mode=unicast&version=auto

realtime:
  spawn_fleet: true
  natnet_port: 15661
  natnet_version: "3.1"
  fleet_groups: [[f1], [f2]]   # each follower in a process of its own; the leader with the NatNet emulator

safety:
  # the lab's box [m] (mocap frame), inside its walls; references are held margin_m further inside
  geofence: {x_m: [-2.0, 2.0], y_m: [-2.0, 2.0], z_max_m: 2.5, margin_m: 0.2}

outputs:
  dir: runs

ftcc:
  assignment_cost: distance     # the paper's Hungarian cost (the default elsewhere is squared_distance)
  replanner: {mode: paper}
  # the paper's shape as it is (beyond the paper, the new shape is turned clear of stopped robots)
  supervisor: {obstacle_clearance_m: 0.0}
  collision: {impedance: true, cbf: false}   # the paper's impedance scheme (§3.2) alone; the default elsewhere is the CBF filter
