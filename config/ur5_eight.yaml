# Issue 7's test scenario: UR5, figure eight (Gerono) x0 + r sin(w s) u1 + (r/2) sin(2 w s) u2, r = 0.12 m, T = 2 pi s,
# in the x-y plane turned 30 deg about x, then 20 deg about z (path_plane_rpy, URDF rpy).
#   bash scripts/run ur5_eight                       # the live loop on this file
#   python -m adaptive_tracker.sim.simulate --robot ur5 --path eight   # offline, same file
# The plant's true_offsets (d1, a2, a3, d4, d5, d6) against nominal (0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
# plus a 0.10 m tool the controller does not know (its nominal tool is 0): the simulator
# takes the truth from this file too. Parameters not set here take the defaults of
# adaptive_tracker/core/params.py (README, Parameters); the gains are the paper's.

adaptive_tracker:
  ros__parameters:
    robot: ur5
    rate_hz: 500.0
    path: figure_eight
    path_center: [0.0, 0.0, 0.0]
    path_size: 0.12
    path_omega: 1.0
    path_plane_rpy: [0.5235987755982988, 0.0, 0.3490658503988659]
    path_start: current
    smooth_start: true
    max_joint_velocity: 3.141592653589793
    tool_bound: 0.3

kinematic_plant:
  ros__parameters:
    robot: ur5
    rate_hz: 1000.0
    true_offsets: [0.10178, -0.43798, -0.37411, 0.09823, 0.11065, 0.06501]
    tool: 0.1

# The physics plant (executable physics_plant, in place of plant): the same arm and truth in
# MuJoCo, the physics parameters at their defaults (test_params_table checks both agree).
physics_plant:
  ros__parameters:
    robot: ur5
    rate_hz: 1000.0
    true_offsets: [0.10178, -0.43798, -0.37411, 0.09823, 0.11065, 0.06501]
    tool: 0.1
