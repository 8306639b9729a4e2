# Franka Emika Panda, modified DH (Craig) as Franka publishes it: row i holds a_{i-1},
# alpha_{i-1} and d_i; the flange is 0.107 m along the last z axis.  Limits (rad, rad/s,
# N m) and masses (kg, link i = child of joint i) are Franka's published figures.
# config/robots/panda.urdf is generated from this file (docs/robots.md).
name: panda
convention: modified
base_link: panda_link0
tip_link: panda_link8
flange: 0.107
tool: true
base_mass: 0.630
joints:
  - {name: panda_joint1, a: 0.0,     d: 0.333, alpha: 0.0,   lower: -2.8973, upper: 2.8973, velocity: 2.175, effort: 87.0, mass: 4.971}
  - {name: panda_joint2, a: 0.0,     d: 0.0,   alpha: -pi/2, lower: -1.7628, upper: 1.7628, velocity: 2.175, effort: 87.0, mass: 0.647}
  - {name: panda_joint3, a: 0.0,     d: 0.316, alpha: pi/2,  lower: -2.8973, upper: 2.8973, velocity: 2.175, effort: 87.0, mass: 3.229}
  - {name: panda_joint4, a: 0.0825,  d: 0.0,   alpha: pi/2,  lower: -3.0718, upper: -0.0698, velocity: 2.175, effort: 87.0, mass: 3.588}
  - {name: panda_joint5, a: -0.0825, d: 0.384, alpha: -pi/2, lower: -2.8973, upper: 2.8973, velocity: 2.61, effort: 12.0, mass: 1.226}
  - {name: panda_joint6, a: 0.0,     d: 0.0,   alpha: pi/2,  lower: -0.0175, upper: 3.7525, velocity: 2.61, effort: 12.0, mass: 1.667}
  - {name: panda_joint7, a: 0.088,   d: 0.0,   alpha: pi/2,  lower: -2.8973, upper: 2.8973, velocity: 2.61, effort: 12.0, mass: 0.736}
q_ini: [0.0, -pi/4, 0.0, -3*pi/4, 0.0, pi/2, pi/4]
