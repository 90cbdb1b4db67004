# Beyond the paper: a degraded robot slows the team, then another robot fails severely.
version: 1
experiment: hexagon_degrade_then_severe
description: "1 + 6 hexagon; f3 degraded (γ 0.3) at 15 s, then f4 (at the back, left behind) severe at 25 s"
mode: lockstep
seed: 2
duration_s: 70

vehicle_types:
  qball_x4:
    kind: uav
    limits: {pwm_min: 0.0, pwm_max: 0.05}
  qgv:
    kind: ugv
    physical: {wheel_radius_m: 0.05, half_track_m: 0.12}
    limits: {wheel_speed_radps: 12.0, safety_radius_m: 0.2}

vehicles:
  - name: leader
    type: qball_x4
    rigid_body_id: 1
    transport: loopback://leader?codec=wire
    initial_pose: {x_m: -1.0, y_m: 0.0, z_m: 0.0, heading_deg: 0}
  - name: f1
    type: qgv
    rigid_body_id: 2
    transport: loopback://f1?codec=wire
    initial_pose: {x_m: -0.254, y_m: 1.065, heading_deg: 145}
  - name: f2
    type: qgv
    rigid_body_id: 3
    transport: loopback://f2?codec=wire
    initial_pose: {x_m: -1.549, y_m: 1.178, heading_deg: 205}
  - name: f3
    type: qgv
    rigid_body_id: 4
    transport: loopback://f3?codec=wire
    initial_pose: {x_m: -2.295, y_m: 0.113, heading_deg: 265}
  - name: f4
    type: qgv
    rigid_body_id: 5
    transport: loopback://f4?codec=wire
    initial_pose: {x_m: -1.746, y_m: -1.065, heading_deg: 325}
  - name: f5
    type: qgv
    rigid_body_id: 6
    transport: loopback://f5?codec=wire
    initial_pose: {x_m: -0.451, y_m: -1.178, heading_deg: 25}
  - name: f6
    type: qgv
    rigid_body_id: 7
    transport: loopback://f6?codec=wire
    initial_pose: {x_m: 0.295, y_m: -0.113, heading_deg: 85}

formation:
  leader: leader
  followers:
    f1: {distance_m: 0.9, angle_deg: 30}
    f2: {distance_m: 0.9, angle_deg: 90}
    f3: {distance_m: 0.9, angle_deg: 150}
    f4: {distance_m: 0.9, angle_deg: 210}
    f5: {distance_m: 0.9, angle_deg: 270}
    f6: {distance_m: 0.9, angle_deg: 330}

trajectory:
  takeoff_height_m: 1.0
  takeoff_start_s: 1.0
  takeoff_duration_s: 4.0
  path_start_s: 10.0
  # A straight leg across the lab: the team leaves the stopped robots behind.
  path: {type: line, end_m: [1.0, 0.0], speed_mps: 0.04}

controller:
  rate_hz: 50
  uav_inner_multiple: 4

simulation:
  physics_rate_hz: 1000
  mocap: {rate_hz: 200, noise_pos_m: 0.0002, noise_rot_deg: 0.05, latency_s: 0.004}
  faults:
    - {t_s: 15.0, vehicle: f3, gamma: [0.3, 0.0]}
    - {t_s: 25.0, vehicle: f4, gamma: [0.9, 0.9]}

ftcc:
  assignment_cost: squared_distance
  # The CBF filter guarantees separation during transfers; a short impedance radius keeps a stopped
  # robot near a new slot from pushing its survivor off it for good.
  collision: {impedance: true, cbf: true, impedance_settings: {radius_m: 0.5}}
