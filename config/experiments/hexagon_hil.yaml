# hexagon_nominal (1 + 6, no fault) as a real-time loopback run: the fleet in three child processes
# (leader + NatNet emulator; f1-f3; f4-f6) on 127.0.0.1 over MAVLink (signed), CAN (socketcand broker)
# and Zenoh. The real-time loop benchmark of issue 6 (`python -m tools.bench.realtime_bench`) runs it.
version: 1
experiment: hexagon_hil
description: "1 + 6 team in real time: leader on signed MAVLink, f1-f3 on CAN (socketcand), f4-f6 on Zenoh, NatNet mocap"
mode: realtime
seed: 2
duration_s: 60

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
    transport: mavlink+udpout://127.0.0.1:14671?sysid=1&key_file=config/keys/sim_leader.key
    initial_pose: {x_m: 0.0, y_m: 0.0, z_m: 0.0, heading_deg: 0}
  - name: f1
    type: qgv
    rigid_body_id: 2
    transport: can+socketcand://127.0.0.1:29671?channel=vcan0
    initial_pose: {x_m: 0.746, y_m: 1.065, heading_deg: 145}
  - name: f2
    type: qgv
    rigid_body_id: 3
    transport: can+socketcand://127.0.0.1:29671?channel=vcan0
    initial_pose: {x_m: -0.549, y_m: 1.178, heading_deg: 205}
  - name: f3
    type: qgv
    rigid_body_id: 4
    transport: can+socketcand://127.0.0.1:29671?channel=vcan0
    initial_pose: {x_m: -1.295, y_m: 0.113, heading_deg: 265}
  - name: f4
    type: qgv
    rigid_body_id: 5
    transport: zenoh://127.0.0.1:7671?mode=peer&prefix=ftcc&listen=tcp/127.0.0.1:7671
    initial_pose: {x_m: -0.746, y_m: -1.065, heading_deg: 325}
  - name: f5
    type: qgv
    rigid_body_id: 6
    transport: zenoh://127.0.0.1:7671?mode=peer&prefix=ftcc&listen=tcp/127.0.0.1:7671
    initial_pose: {x_m: 0.549, y_m: -1.178, heading_deg: 25}
  - name: f6
    type: qgv
    rigid_body_id: 7
    transport: zenoh://127.0.0.1:7671?mode=peer&prefix=ftcc&listen=tcp/127.0.0.1:7671
    initial_pose: {x_m: 1.295, y_m: -0.113, heading_deg: 85}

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
  path: {type: circle, center_m: [0.0, -0.5], radius_m: 0.5, speed_mps: 0.06, laps: 1.0}

controller:
  rate_hz: 50
  uav_inner_multiple: 4

simulation:
  physics_rate_hz: 1000
  mocap: {rate_hz: 200, noise_pos_m: 0.0002, noise_rot_deg: 0.05, latency_s: 0.004}

mocap:
  source: natnet://127.0.0.1:15671?mode=unicast&version=auto

realtime:
  spawn_fleet: true
  natnet_port: 15671
  natnet_version: "3.1"
  pose_feed_port: 15530
  fleet_groups: [[f1, f2, f3], [f4, f5, f6]]

safety:
  # the lab's box [m] (mocap frame), inside its walls; references are held margin_m further inside
  geofence: {x_m: [-2.5, 2.5], y_m: [-2.5, 2.5], z_max_m: 2.5, margin_m: 0.2}

outputs:
  dir: runs
