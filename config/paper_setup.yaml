# The paper's setup (Xu & Zhou, Sec. 4.1-4.2: circle), for the plant, the controller and the recorder:
#   --ros-args --params-file config/paper_setup.yaml
# Every value equals the default in adaptive_tracker/core/params.py (checked by
# test/test_params_table.py); see README.md for units, ranges and meanings.
# Doubles may be written as integers (k1: 50): the nodes coerce them.

adaptive_tracker:
  ros__parameters:
    robot: planar4
    robot_description: ''
    base_link: ''
    tip_link: ''
    rate_hz: 500.0
    joint_names: ['joint1', 'joint2', 'joint3', 'joint4']
    a_nominal: [0.25, 0.25, 0.12, 0.18]
    q_ini: [0.0, 0.0, 1.5707963267948966, 0.0]
    path: circle
    path_center: [0.4, 0.3]
    path_size: 0.2
    path_omega: 2.0
    path_plane_rpy: [0.0, 0.0, 0.0]
    path_start: center
    frame_id: base_link
    path_size2: 0.1
    path_ratio: [3.0, 2.0]
    path_phase: 0.0
    path_waypoints: [0.1, 0.1, -0.1, 0.1, -0.1, -0.1, 0.1, -0.1]
    path_duration: 4.0
    path_closed: true
    reference: path
    reference_max_speed: 0.2
    reference_max_accel: 1.0
    reference_max_jump: 0.1
    k_null: 1.0
    task: position
    orientation_reference: hold
    orientation_rpy: [0.0, 0.0, 0.0]
    orientation_gain: 20.0
    orientation_weight: 0.1
    reference_max_angular_speed: 0.2
    orientation_source: model
    approach_speed: 0.1
    approach_distance: 0.01
    max_joint_acceleration: 20.0
    joint_limit_margin: 0.05
    joint_limit_gain: 120.0
    joint_limit_zone: 0.05
    command_claim_wait: 4.0
    autostart: true
    lock_parameters: false
    lock_services: false
    command_key_file: ''
    k1: 50.0
    k2: 10.0
    k3: 50.0
    gamma: 10.0
    k_max: 10.0
    k_return: 2.0
    return_tolerance: 0.005
    lam: 40.0
    adaptation: true
    repeatability: true
    smooth_start: true
    smooth_start_duration: 0.5
    max_joint_velocity: 5.0
    measurement_timeout: 0.05
    sensor_fusion: true
    sensor_noise: 0.0
    sensor_outlier_gate: 6.0
    sensor_frame_rpy: [0.0, 0.0, 0.0]
    estimate_sensor_frame: true
    sensor_stamp_error: 0.0
    estimate_stamp_error: true
    max_stamp_error: 0.05
    sensor_outlier_limit: 10
    pose_timeout: 0.2
    arm_command_timeout: 0.05
    command_latency: 0.0005
    actuator_time_constant: 0.0
    estimate_actuator_lag: true
    damping: 0.01
    singular_threshold: 0.05
    a_bound_ratio: 0.5
    tool_bound: 0.3
    monitor_rate_hz: 50.0
    estimate_file: ''
    realtime_priority: 0

kinematic_plant:
  ros__parameters:
    robot: planar4
    robot_description: ''
    base_link: ''
    tip_link: ''
    rate_hz: 1000.0
    joint_names: ['joint1', 'joint2', 'joint3', 'joint4']
    a_true: [0.3, 0.3, 0.1, 0.2]
    true_offsets: [0.3, 0.3, 0.1, 0.2]
    tool: 0.0
    q0: [0.0, 0.0, 1.5707963267948966, 0.0]
    frame_id: base_link
    exclusive_commands: true
    handover_silence: 1.0
    command_key_file: ''
    command_key_file_next: ''
    command_timeout: 0.05
    noise_joint_std: 0.0
    sensor: 'ideal'
    sensor_rate_hz: -1.0
    sensor_latency: -1.0
    noise_ee_std: -1.0
    sensor_outlier_rate: -1.0
    sensor_outlier_size: -1.0
    sensor_stamp_error: 0.0
    sensor_frame_xyz: [0.0, 0.0, 0.0]
    sensor_frame_rpy: [0.0, 0.0, 0.0]
    sensor_frame_id: ''
    delay: 0.0
    dropout: 0.0
    seed: 0
    joint_limit_behaviour: stop
    realtime_priority: 0

# The physics plant (executable physics_plant, in place of plant): the same arm in MuJoCo.
physics_plant:
  ros__parameters:
    robot: planar4
    robot_description: ''
    base_link: ''
    tip_link: ''
    rate_hz: 1000.0
    joint_names: ['joint1', 'joint2', 'joint3', 'joint4']
    a_true: [0.3, 0.3, 0.1, 0.2]
    true_offsets: [0.3, 0.3, 0.1, 0.2]
    tool: 0.0
    q0: [0.0, 0.0, 1.5707963267948966, 0.0]
    frame_id: base_link
    exclusive_commands: true
    handover_silence: 1.0
    command_key_file: ''
    command_key_file_next: ''
    command_timeout: 0.05
    noise_joint_std: 0.0
    sensor: 'ideal'
    sensor_rate_hz: -1.0
    sensor_latency: -1.0
    noise_ee_std: -1.0
    sensor_outlier_rate: -1.0
    sensor_outlier_size: -1.0
    sensor_stamp_error: 0.0
    sensor_frame_xyz: [0.0, 0.0, 0.0]
    sensor_frame_rpy: [0.0, 0.0, 0.0]
    sensor_frame_id: ''
    delay: 0.0
    dropout: 0.0
    seed: 0
    joint_limit_behaviour: stop
    realtime_priority: 0
    velocity_loop_hz: 100.0
    physics_timestep: 0.0005
    joint_damping: 1.0
    joint_armature: 0.1
    link_density: 1000.0
    link_radius: 0.05
    gravity: true

recorder:
  ros__parameters:
    output: .
    topics: ['joint_states', 'ee_pose', 'joint_velocity_commands', 'link_length_estimate',
             'tracking_error', 'desired_pose', '/diagnostics', 'ee_pose_true']
    max_file_size_mb: 0.0
    compression: zstd
    flush_period: 1.0
    params_file: ''

# command_gate (executable command_gate): verifies signed commands in front of a real arm's
# driver (README, Signed commands); not part of the simulated loop. It refuses to start
# without command_key_file.
command_gate:
  ros__parameters:
    robot: planar4
    robot_description: ''
    base_link: ''
    tip_link: ''
    joint_names: ['joint1', 'joint2', 'joint3', 'joint4']
    output_topic: /forward_velocity_controller/commands
    command_key_file: ''
    command_key_file_next: ''
    command_timeout: 0.05
    zero_repeat: 0.5
    exclusive_commands: true
    handover_silence: 1.0
    realtime_priority: 0
