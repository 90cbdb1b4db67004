# Beyond the paper: the team of Case 1 (Sect. 4.2) in the 4 m × 4 m lab's geofence. At t = 15 s the
# first follower's motors turn the wrong way (reversed polarity, or a rigid body defined with the robot
# turned around): its actuators work, so its FDD reports nothing, and it drives away from its slot. The
# fence stops it when its tracked position leaves the lab's box and the survivor takes (0.75 m, 90°).
version: 1
experiment: paper_geofence_runaway
description: "Case 1 team in the lab fence: f1 miswired at t = 15 s drives off, is stopped at the fence; f2 takes (0.75 m, 90°)"
mode: lockstep
seed: 1
duration_s: 40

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
    transport: loopback://leader?codec=wire
    initial_pose: {x_m: -0.5652, y_m: 0.4467, z_m: 0.0, heading_deg: 0}
  - name: f1
    type: qgv
    rigid_body_id: 2
    transport: loopback://f1?codec=wire
    initial_pose: {x_m: -1.1, y_m: 0.98, heading_deg: 45}
  - name: f2
    type: qgv
    rigid_body_id: 3
    transport: loopback://f2?codec=wire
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
  miswired: [{vehicle: f1, t_s: 15.0, kind: reversed}]

safety:
  # the lab's box [m] (mocap frame), 0.2 m inside its walls; references are held a further 0.2 m inside
  geofence: {x_m: [-2.0, 2.0], y_m: [-2.0, 2.0], z_max_m: 2.5, margin_m: 0.2}

mocap:
  source: sim://

outputs:
  dir: runs

ftcc:
  assignment_cost: distance     # the paper's Hungarian cost (the default elsewhere is squared_distance)
  replanner: {mode: paper}
  # the paper's shape as it is (beyond the paper, the new shape is turned clear of stopped robots)
  supervisor: {obstacle_clearance_m: 0.0}
  collision: {impedance: true, cbf: false}   # the paper's impedance scheme (§3.2) alone; the default elsewhere is the CBF filter
